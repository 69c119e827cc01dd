//! Opening a capture folder from Rust: which images are taken, which are
//! left out and why, and the errors a bad folder gets (each names its file).

use im360::pipeline::{matches, Context};
use im360::scene::capture::{self, Capture};
use std::path::Path;

mod common;
use common::{small_capture, Scratch};

fn tmp(tag: &str) -> Scratch {
    common::tmp("capture", tag)
}

fn open_error(dir: &Path) -> String {
    format!("{:#}", Capture::open(dir).unwrap_err())
}

#[test]
fn copies_are_left_out_and_clashing_names_sizes_and_corrupt_files_are_refused_at_open() {
    let d = tmp("captures");
    let cap = small_capture(&d.0, 3);
    // A byte-for-byte copy is left out, and named; its pairs are skipped.
    std::fs::copy(cap.join("images/p1.png"), cap.join("images/p1_copy.png")).unwrap();
    std::fs::write(cap.join("pairs.txt"), "p0.png p1.png\np1.png p1_copy.png\np0.png p2.png\n").unwrap();
    let c = Capture::open(&cap).unwrap();
    assert_eq!(c.duplicates, [("p1_copy.png".to_string(), "p1.png".to_string())]);
    assert_eq!(c.names, ["p0.png", "p1.png", "p2.png"]);
    let matches::Outcome::Matched(r) = matches::run(&Context::new(d.0.join("m")), &c, &Default::default()).unwrap() else {
        panic!("no shard asked for")
    };
    assert_eq!(r.pairs, 2, "the copy's pair is skipped: {r:?}");
    // A pairs file naming an image the capture does not have: the line and the name.
    std::fs::write(cap.join("pairs.txt"), "p0.png p1.png\np0.png zebra.png\n").unwrap();
    let e = format!("{:#}", matches::run(&Context::new(d.0.join("m")), &c, &Default::default()).err().unwrap());
    assert!(e.contains("pairs.txt:2") && e.contains("zebra.png"), "{e}");
    std::fs::remove_file(cap.join("pairs.txt")).unwrap();
    // Two images of one stem would share a mask and outputs.
    std::fs::copy(cap.join("images/p2.png"), cap.join("images/p2.jpg")).unwrap();
    let e = open_error(&cap);
    assert!(e.contains("p2.jpg") && e.contains("p2.png") && e.contains("rename or remove"), "{e}");
    std::fs::remove_file(cap.join("images/p2.jpg")).unwrap();
    // Panoramas of two sizes, and one that is not 2:1, fail at open.
    image::RgbImage::new(128, 64).save(cap.join("images/p3.png")).unwrap();
    let e = open_error(&cap);
    assert!(e.contains("p3.png") && e.contains("128x64") && e.contains("64x32") && e.contains("one size"), "{e}");
    image::RgbImage::new(64, 64).save(cap.join("images/p3.png")).unwrap();
    let e = open_error(&cap);
    assert!(e.contains("p3.png") && e.contains("2:1"), "{e}");
    // A corrupt image in the folder is named at open.
    std::fs::write(cap.join("images/p3.png"), b"not a png at all").unwrap();
    let e = open_error(&cap);
    assert!(e.contains("p3.png") && e.contains("cannot decode"), "{e}");
    // An empty images/ folder, and a folder with no images/ at all.
    let empty = d.0.join("empty");
    std::fs::create_dir_all(empty.join("images")).unwrap();
    let e = open_error(&empty);
    assert!(e.contains("images") && e.contains("no JPEG or PNG"), "{e}");
    assert!(open_error(&d.0).contains("no images/ folder"));
}

/// A smooth 2:1 test panorama in 16-bit RGB, from which the 8-bit, grey
/// and alpha variants are made.
fn panorama16(w: u32, h: u32) -> image::ImageBuffer<image::Rgb<u16>, Vec<u16>> {
    image::ImageBuffer::from_fn(w, h, |x, y| image::Rgb([(x * 65535 / w) as u16, (y * 65535 / h) as u16, (((x + y) % 17) * 3855) as u16]))
}

fn worst_difference(a: &image::RgbaImage, b: &image::RgbaImage) -> i32 {
    a.pixels().zip(b.pixels()).flat_map(|(p, q)| (0..4).map(move |i| (p.0[i] as i32 - q.0[i] as i32).abs())).max().unwrap()
}

#[test]
fn grey_16_bit_and_alpha_panoramas_load_as_their_8_bit_rgb_twin() {
    let d = tmp("formats");
    let (w, h) = (96, 48);
    let rgb16 = panorama16(w, h);
    let rgb8 = image::DynamicImage::ImageRgb16(rgb16.clone()).to_rgb8();
    rgb8.save(d.0.join("rgb8.png")).unwrap();
    rgb16.save(d.0.join("rgb16.png")).unwrap();
    // Alpha is not a mask: half the panorama transparent changes nothing.
    let rgba = image::RgbaImage::from_fn(w, h, |x, y| {
        let p = rgb8.get_pixel(x, y).0;
        image::Rgba([p[0], p[1], p[2], if x < w / 2 { 0 } else { 255 }])
    });
    rgba.save(d.0.join("rgba8.png")).unwrap();
    let grey16 = image::DynamicImage::ImageRgb16(rgb16).to_luma16();
    grey16.save(d.0.join("grey16.png")).unwrap();
    let grey8 = image::DynamicImage::ImageLuma16(grey16).to_luma8();
    grey8.save(d.0.join("grey8.png")).unwrap();
    let load = |stem: &str| capture::load_erp(&d.0.join(format!("{stem}.png"))).unwrap().to_rgba8();
    let base = load("rgb8");
    for stem in ["rgb16", "rgba8"] {
        let worst = worst_difference(&base, &load(stem));
        assert!(worst <= 1, "{stem} differs from its 8-bit RGB twin by {worst} levels");
    }
    let grey = load("grey8");
    let worst = worst_difference(&grey, &load("grey16"));
    assert!(worst <= 1, "16-bit grey differs from 8-bit grey by {worst} levels");
    // Grey loads as R = G = B, opaque.
    assert!(grey.pixels().all(|p| p.0[0] == p.0[1] && p.0[1] == p.0[2] && p.0[3] == 255));
}

#[test]
fn a_name_the_outputs_cannot_hold_is_refused_at_open_with_the_fix() {
    let d = tmp("names");
    let cap = small_capture(&d.0, 2);
    std::fs::rename(cap.join("images/p1.png"), cap.join("images/pano 001.png")).unwrap();
    let e = open_error(&cap);
    assert!(e.contains("pano 001.png") && e.contains("a space") && e.contains("\"pano_001.png\""), "{e}");
}

#[test]
fn entries_that_are_not_images_or_masks_are_named_with_the_reason() {
    let d = tmp("entries");
    let cap = small_capture(&d.0, 3);
    // An upper-case extension is an image like any other.
    std::fs::rename(cap.join("images/p2.png"), cap.join("images/p2.PNG")).unwrap();
    std::fs::create_dir_all(cap.join("images/x.jpg")).unwrap();
    std::os::unix::fs::symlink(d.0.join("gone.png"), cap.join("images/dangling.png")).unwrap();
    std::fs::write(cap.join("images/notes.txt"), "taken on tuesday").unwrap();
    // Masks: one in upper case, one JPEG, one of no image, one whose stem differs in case.
    std::fs::create_dir_all(cap.join("masks")).unwrap();
    let mask = image::GrayImage::from_pixel(64, 32, image::Luma([255]));
    mask.save(cap.join("masks/p0.PNG")).unwrap();
    std::fs::write(cap.join("masks/p1.jpg"), b"jpeg bytes").unwrap();
    mask.save(cap.join("masks/p9.png")).unwrap();
    mask.save(cap.join("masks/P2.png")).unwrap();
    let c = Capture::open(&cap).unwrap();
    assert_eq!(c.names, ["p0.png", "p1.png", "p2.PNG"]);
    assert_eq!(c.masks.iter().map(|m| m.is_some()).collect::<Vec<_>>(), [true, false, false]);
    let why = |name: &str| -> String {
        let e = c.skipped.iter().find(|s| s.path.ends_with(name)).unwrap_or_else(|| panic!("{name} not named: {:?}", c.skipped));
        e.why.clone()
    };
    assert_eq!(why("images/x.jpg"), "a directory");
    assert!(why("images/dangling.png").contains("gone.png") && why("images/dangling.png").contains("does not exist"));
    assert!(why("images/notes.txt").contains("not a JPEG or PNG"));
    assert!(why("masks/p1.jpg").contains("must be a PNG"));
    assert!(why("masks/p9.png").contains("no image has the stem \"p9\""));
    assert!(why("masks/P2.png").contains("differs in case"));
    assert_eq!(c.skipped.len(), 6, "{:?}", c.skipped);
    // A folder of nothing but such entries says what it found.
    let only = d.0.join("only");
    std::fs::create_dir_all(only.join("images/sub.png")).unwrap();
    let e = open_error(&only);
    assert!(e.contains("no JPEG or PNG") && e.contains("sub.png: a directory"), "{e}");
}

/// CRC-32 (ISO-HDLC), as PNG's chunks carry it.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

#[test]
fn a_header_claiming_a_huge_image_is_refused_with_its_size_and_the_limit() {
    let d = tmp("bombs");
    let cap = small_capture(&d.0, 2);
    // A PNG whose IHDR claims 100000x50000 (the CRC made to match).
    let mut png = std::fs::read(cap.join("images/p1.png")).unwrap();
    png[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    png[20..24].copy_from_slice(&50_000u32.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(cap.join("images/p1.png"), &png).unwrap();
    let e = open_error(&cap);
    assert!(e.contains("p1.png") && e.contains("100000x50000") && e.contains("5000 megapixels") && e.contains("16384x8192"), "{e}");
    let e = format!("{:#}", capture::load_erp(&cap.join("images/p1.png")).unwrap_err());
    assert!(e.contains("100000x50000") && !e.contains("corrupt"), "{e}");
    // A JPEG whose frame header claims 65534x32767.
    let jpeg = d.0.join("big.jpg");
    image::RgbImage::from_pixel(64, 32, image::Rgb([9, 9, 9])).save(&jpeg).unwrap();
    let mut b = std::fs::read(&jpeg).unwrap();
    let sof = b.windows(2).position(|w| w == [0xFF, 0xC0]).expect("a baseline frame header");
    b[sof + 5..sof + 7].copy_from_slice(&32_767u16.to_be_bytes());
    b[sof + 7..sof + 9].copy_from_slice(&65_534u16.to_be_bytes());
    std::fs::write(&jpeg, &b).unwrap();
    let e = format!("{:#}", capture::load_erp(&jpeg).unwrap_err());
    assert!(e.contains("65534x32767") && e.contains("megapixels"), "{e}");
}

#[test]
fn a_truncated_last_image_is_found_before_the_first_feature() {
    let d = tmp("truncated");
    let cap = small_capture(&d.0, 3);
    let jpeg = cap.join("images/p9.jpg");
    image::RgbImage::from_fn(64, 32, |x, y| image::Rgb([(x * 3) as u8, (y * 7) as u8, 50])).save(&jpeg).unwrap();
    let bytes = std::fs::read(&jpeg).unwrap();
    std::fs::write(&jpeg, &bytes[..bytes.len() - 60]).unwrap();
    // Its header is whole, so the folder opens; the stage decodes every image first.
    let c = Capture::open(&cap).unwrap();
    let ctx = Context::new(d.0.join("m"));
    let e = format!("{:#}", matches::run(&ctx, &c, &Default::default()).err().unwrap());
    assert!(e.contains("p9.jpg") && e.contains("truncated"), "{e}");
    assert!(!ctx.out().join("features").exists(), "features were extracted before the check");
    let e = format!("{:#}", c.verify(|_| ()).unwrap_err());
    assert!(e.contains("p9.jpg"), "{e}");
}
