//! Encoding drawn RGB frames: an animated GIF on one fixed global palette, and a PNG.
//!
//! Every frame is drawn from a small set of known colours (see [`super::scene::palette`]), so
//! there is nothing to quantise per frame: a pixel's palette index is one lookup in a table built
//! once. Per-frame NeuQuant would cost more than everything else put together.

use anyhow::{Context, Result, bail};

/// Bits kept per channel in the lookup table: 6 (2^18 cells) keeps palette colours apart and builds
/// in a few milliseconds.
const LUT_BITS: u32 = 6;

/// A global palette of at most 255 colours plus one transparent index after them, and the
/// nearest-colour table over RGB.
pub struct Palette {
    rgb: Vec<[u8; 3]>,
    lut: Vec<u8>,
}

impl Palette {
    /// The palette of `colours`, in order (the first is index 0). Panics beyond 255 colours: the
    /// GIF's 256th index is the transparent one.
    pub fn new(colours: &[[u8; 3]]) -> Self {
        assert!(
            !colours.is_empty() && colours.len() <= 255,
            "a GIF palette holds 1–255 colours and the transparent index"
        );
        let cells = 1usize << LUT_BITS;
        let step = 256 / cells as i32;
        let mut lut = vec![0u8; cells * cells * cells];
        for (cell, slot) in lut.iter_mut().enumerate() {
            // The centre of the cell, in 8-bit units.
            let c = [
                (cell >> (2 * LUT_BITS)) as i32,
                (cell >> LUT_BITS) as i32 & (cells as i32 - 1),
                cell as i32 & (cells as i32 - 1),
            ]
            .map(|v| v * step + step / 2);
            let mut best = (i32::MAX, 0);
            for (i, p) in colours.iter().enumerate() {
                let d: i32 = (0..3).map(|k| (c[k] - i32::from(p[k])).pow(2)).sum();
                if d < best.0 {
                    best = (d, i);
                }
            }
            *slot = best.1 as u8;
        }
        Self {
            rgb: colours.to_vec(),
            lut,
        }
    }

    /// The palette index nearest to an RGB colour.
    pub fn index_of(&self, rgb: [u8; 3]) -> u8 {
        let s = 8 - LUT_BITS;
        let cell = (usize::from(rgb[0] >> s) << (2 * LUT_BITS))
            | (usize::from(rgb[1] >> s) << LUT_BITS)
            | usize::from(rgb[2] >> s);
        self.lut[cell]
    }

    /// Palette indices of a packed RGB buffer.
    pub fn indices(&self, rgb: &[u8]) -> Vec<u8> {
        rgb.chunks_exact(3)
            .map(|p| self.index_of([p[0], p[1], p[2]]))
            .collect()
    }

    /// The index that shows the frame before (never a colour's).
    pub fn transparent(&self) -> u8 {
        self.rgb.len() as u8
    }

    /// The palette as the GIF header wants it: r, g, b, r, g, b, … (the transparent slot last).
    pub fn flat(&self) -> Vec<u8> {
        self.rgb
            .iter()
            .chain([&[0, 0, 0]])
            .flatten()
            .copied()
            .collect()
    }
}

/// One GIF frame of `width` × `height` palette `indices`, LZW-compressed already so that frames
/// can be compressed in parallel and written in order. Pixels equal to those of `previous` (the
/// frame shown before, if any) are written transparent: long runs of one index compress to almost
/// nothing, and most of the picture (sky, panels, ground) does not change between steps.
/// `delay_cs` is in hundredths of a second.
pub fn gif_frame(
    palette: &Palette,
    indices: &[u8],
    previous: Option<&[u8]>,
    width: u16,
    height: u16,
    delay_cs: u16,
) -> gif::Frame<'static> {
    let t = palette.transparent();
    let pixels: Vec<u8> = match previous {
        Some(p) => indices
            .iter()
            .zip(p)
            .map(|(&i, &before)| if i == before { t } else { i })
            .collect(),
        None => indices.to_vec(),
    };
    let mut frame = gif::Frame::from_indexed_pixels(width, height, pixels, Some(t));
    frame.delay = delay_cs;
    // Keep: the next frame draws over this one.
    frame.dispose = gif::DisposalMethod::Keep;
    frame.make_lzw_pre_encoded();
    frame
}

/// An endlessly looping GIF of `frames` (from [`gif_frame`]) on `palette`.
pub fn gif_bytes(
    palette: &Palette,
    width: u16,
    height: u16,
    frames: &[gif::Frame<'static>],
) -> Result<Vec<u8>> {
    if frames.is_empty() {
        bail!("no frame to encode");
    }
    let mut out = Vec::new();
    {
        let mut enc =
            gif::Encoder::new(&mut out, width, height, &palette.flat()).context("GIF header")?;
        enc.set_repeat(gif::Repeat::Infinite)
            .context("GIF loop block")?;
        for f in frames {
            enc.write_lzw_pre_encoded_frame(f).context("GIF frame")?;
        }
    }
    Ok(out)
}

/// A PNG of a `width` × `height` RGB buffer.
pub fn png_bytes(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().context("PNG header")?;
        w.write_image_data(rgb).context("PNG data")?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn palette_colours_map_to_themselves_and_others_to_the_nearest() {
        let colours = [[0, 0, 0], [255, 255, 255], [200, 30, 30], [30, 30, 200]];
        let p = Palette::new(&colours);
        for (i, c) in colours.iter().enumerate() {
            assert_eq!(p.index_of(*c), i as u8);
        }
        assert_eq!(p.index_of([180, 50, 40]), 2);
        assert_eq!(p.index_of([240, 240, 250]), 1);
    }

    #[test]
    fn a_gif_decodes_back_to_its_frames_with_unchanged_pixels_transparent() {
        let p = Palette::new(&[[0, 0, 0], [255, 0, 0]]);
        let (w, h) = (4u16, 3u16);
        let mut red = vec![0u8; 36];
        red.chunks_exact_mut(3).for_each(|px| px[0] = 255);
        red[..3].copy_from_slice(&[0, 0, 0]);
        let (black, red) = (p.indices(&[0u8; 36]), p.indices(&red));
        let frames = [
            gif_frame(&p, &black, None, w, h, 10),
            gif_frame(&p, &red, Some(&black), w, h, 10),
        ];
        let bytes = gif_bytes(&p, w, h, &frames).unwrap();
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::Indexed);
        let mut d = opts.read_info(bytes.as_slice()).unwrap();
        let mut got = Vec::new();
        while let Some(f) = d.read_next_frame().unwrap() {
            got.push((f.delay, f.transparent, f.buffer.to_vec()));
        }
        let mut second = vec![1; 12];
        second[0] = 2;
        assert_eq!(got, vec![(10, Some(2), vec![0; 12]), (10, Some(2), second)]);
    }
}
