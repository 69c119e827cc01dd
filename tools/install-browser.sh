#!/usr/bin/env bash
# Installs Debian's chromium for the screenshot test of report.html (a
# headless browser renders it and the test checks that the page is not
# blank). Best effort: without it the test checks the HTML as text only.
set -uo pipefail
if command -v chromium >/dev/null; then
    echo "chromium already installed"
    exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq && $SUDO apt-get install -y -qq chromium >/dev/null
