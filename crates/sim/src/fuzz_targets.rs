//! Fuzzing entry points of the dataset files the trainer reads, shared by the bounded stable
//! test (`crates/sim/tests/fuzz_dataset.rs`) and the libFuzzer targets under `fuzz/`: the grey
//! PNG depth and label images, and the bit-packed collision labels.

use crate::io::{MAX_PNG_BYTES, decode_png_grey, packbits, unpackbits};

/// Rewrites the CRC of every whole chunk after the 8-byte signature, so that mutated bytes
/// reach the decoder's checks past the checksum (a file with a bad CRC is refused first).
pub fn fix_png_crcs(png: &mut [u8]) {
    let mut at = 8;
    while let Some(len) = png.get(at..at + 4).map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]) as usize) {
        let Some(end) = at.checked_add(8).and_then(|e| e.checked_add(len)) else { return };
        if end + 4 > png.len() {
            return;
        }
        let crc = crc32fast::hash(&png[at + 4..end]);
        png[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        at = end + 4;
    }
}

/// A depth or label PNG (its chunk CRCs made to match, see [`fix_png_crcs`]): decoded to one
/// sample per pixel, or refused with a reason, and never an image buffer larger than
/// [`MAX_PNG_BYTES`].
pub fn dataset_png(data: &[u8]) {
    let mut data = data.to_vec();
    fix_png_crcs(&mut data);
    match decode_png_grey(&data) {
        Ok((w, h, samples)) => {
            assert_eq!(samples.len() as u64, w as u64 * h as u64, "{w}x{h} image with {} samples", samples.len());
            assert!(samples.len() * 2 <= MAX_PNG_BYTES);
        }
        Err(reason) => assert!(!reason.is_empty()),
    }
}

/// Bit-packed label rows (`collision_free_*.npy`): the first two bytes give the bits per row
/// (little-endian u16), the rest is the packed data. Whole rows unpack to `n` bits each and
/// pack back to the same bits; anything else is refused.
pub fn dataset_packbits(data: &[u8]) {
    let Some((n, bytes)) = data.split_first_chunk::<2>() else { return };
    let n = u16::from_le_bytes(*n) as usize;
    let Some(bits) = unpackbits(bytes, n) else {
        assert!(n == 0 || !bytes.len().is_multiple_of(n.div_ceil(8)), "whole rows of {n} bits refused ({} bytes)", bytes.len());
        return;
    };
    let rows = if n == 0 { 0 } else { bytes.len() / n.div_ceil(8) };
    assert_eq!(bits.len(), rows * n, "{} bytes of {n}-bit rows gave {} bits", bytes.len(), bits.len());
    assert_eq!(unpackbits(&packbits(&bits, n), n).as_ref(), Some(&bits), "packbits does not invert unpackbits");
}

/// Seeds: grey PNGs of both bit depths (compressed and not), a colour one, and packed rows.
pub mod seeds {
    fn png(width: u32, height: u32, depth: png::BitDepth, color: png::ColorType, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(color);
        enc.set_depth(depth);
        enc.set_compression(png::Compression::Fast);
        if let Ok(mut w) = enc.write_header() {
            let _ = w.write_image_data(data);
            let _ = w.finish();
        }
        out
    }

    pub fn dataset_png() -> Vec<Vec<u8>> {
        let depth: Vec<u8> = (0..16u16 * 12).flat_map(|i| (500 + i * 3).to_be_bytes()).collect();
        let label: Vec<u8> = (0..16u8 * 12).map(|i| i / 40).collect();
        let rgb: Vec<u8> = (0..4u8 * 3 * 3).collect();
        vec![
            png(16, 12, png::BitDepth::Sixteen, png::ColorType::Grayscale, &depth),
            png(16, 12, png::BitDepth::Eight, png::ColorType::Grayscale, &label),
            png(4, 3, png::BitDepth::Eight, png::ColorType::Rgb, &rgb),
            png(1, 1, png::BitDepth::Sixteen, png::ColorType::Grayscale, &[0, 0]),
        ]
    }

    pub fn dataset_packbits() -> Vec<Vec<u8>> {
        let with_n = |n: u16, body: &[u8]| [n.to_le_bytes().as_slice(), body].concat();
        vec![with_n(12, &[0b1010_0000, 0xf0, 0xff, 0x10]), with_n(48, &[0xa5; 18]), with_n(3, &[0xe0]), with_n(0, &[])]
    }
}
