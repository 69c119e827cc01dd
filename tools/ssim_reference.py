"""Reference PSNR/SSIM values for src/eval/image.rs, from scikit-image.

Builds the same deterministic `pattern` images as the Rust test (in f32, as
Rust stores them) and prints structural_similarity with the standard
Gaussian window (sigma 1.5, no sample-covariance correction) and PSNR.
Usage: python3 tools/ssim_reference.py
"""
import numpy as np
from skimage.metrics import structural_similarity, peak_signal_noise_ratio


def pattern(w, h, phase):
    img = np.zeros((h, w, 3), dtype=np.float32)
    for y in range(h):
        for x in range(w):
            fx, fy = np.float32(x), np.float32(y)
            checker = np.float32(((x // 4 + y // 4) % 2)) - np.float32(0.5)
            v = np.float32(0.5) + np.float32(0.25) * np.sin(np.float32(0.3) * fx + np.float32(phase)) * np.cos(np.float32(0.2) * fy) + np.float32(0.2) * checker
            b = np.sin(np.float32(0.05) * (fx + fy) + np.float32(phase)) * np.float32(0.3) + np.float32(0.5)
            img[y, x] = (v, np.float32(0.8) - np.float32(0.5) * v, b)
    return img.astype(np.float64)


a = pattern(64, 48, 0.0)
b = pattern(64, 48, 0.7)
s = structural_similarity(a, b, channel_axis=2, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
p = peak_signal_noise_ratio(a, b, data_range=1.0)
print(f"SSIM {s:.8f}")
print(f"PSNR {p:.8f}")
