//! `render`: pictures of one rollout — an animated GIF and a PNG film strip beside it.
//!
//! The rollout is the evaluator's own ([`crate::eval::run_from_base_observed`]): the same
//! controller, observation space, seed and start state as `sim` and `eval`, watched at every
//! control step. Frames are drawn with plotters into RGB buffers ([`scene`]) through a pinhole
//! camera ([`camera`]) in parallel, mapped onto one fixed palette and LZW-compressed
//! ([`encode`]), and written with [`write_atomic`], so a reader never sees half a file.
//!
//! Units: positions in m (world frame, z up, the robot heading +x), tensions in N, times in s.

pub mod camera;
mod encode;
pub mod ground;
mod scene;

use crate::eval::{self, ControllerSpec};
use anyhow::{Context, Result, bail};
use camera::{Camera, CameraMode};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tt4_shared::params::SimConfig;
use tt4_shared::rollout::RolloutSummary;
use tt4_shared::run::write_atomic;
use tt4_shared::sim::start::HEADING;
use tt4_shared::state::{CABLES, NODES};

/// How to draw.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub camera: CameraMode,
    /// Frames per second of the GIF (and of simulated time): at most the control rate.
    pub fps: f64,
    /// Frame size (px).
    pub width: u32,
    pub height: u32,
}

/// Largest frame side (px): the GIF format's limit is 65535, memory and time run out well before.
pub const MAX_SIDE_PX: u32 = 4096;
/// Frames drawn at once: enough to keep several cores busy, few enough that memory stays small.
const CHUNK_FRAMES: usize = 32;
/// Frames in the film strip, at most.
const STRIP_FRAMES: usize = 10;
const STRIP_COLUMNS: usize = 5;
/// Height of the time label above each film-strip cell (px).
const STRIP_LABEL_PX: usize = 20;

impl RenderOptions {
    /// Checks the options against the simulator's control period (s); errors name the flag.
    pub fn validate(&self, control_period_s: f64) -> Result<()> {
        let rate = 1.0 / control_period_s;
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= rate + 1e-9) {
            bail!(
                "--fps = {}: must be > 0 and at most the control rate, {rate} Hz",
                self.fps
            );
        }
        for (flag, v) in [("--width", self.width), ("--height", self.height)] {
            if !(16..=MAX_SIDE_PX).contains(&v) {
                bail!("{flag} = {v}: must be between 16 and {MAX_SIDE_PX} px");
            }
        }
        Ok(())
    }
}

/// The robot at one drawn instant.
struct Snapshot {
    /// Control steps since the start.
    step: usize,
    nodes: [[f64; 3]; NODES],
    tensions: [f64; CABLES],
}

/// What a rollout looked like: a snapshot per frame and the CoM at every control step.
struct Recording {
    snapshots: Vec<Snapshot>,
    /// CoM (m, world) after 0, 1, 2, … control steps.
    coms: Vec<[f64; 3]>,
    summary: RolloutSummary,
}

/// What [`render`] wrote.
#[derive(Debug)]
pub struct RenderReport {
    pub gif: PathBuf,
    pub png: PathBuf,
    pub frames: usize,
    pub gif_bytes: usize,
    /// Wall time of the rollout and of drawing and encoding (s).
    pub simulate_s: f64,
    pub draw_s: f64,
    pub summary: RolloutSummary,
}

/// The film strip beside `gif`: the same stem, `.png`.
pub fn strip_path(gif: &Path) -> PathBuf {
    gif.with_extension("png")
}

/// Rolls `spec` out from `base` for `seconds` (s) and writes the GIF `out` and its film strip.
pub fn render(
    spec: &ControllerSpec,
    config: &SimConfig,
    base: usize,
    seconds: f64,
    seed: u64,
    opts: &RenderOptions,
    out: &Path,
) -> Result<RenderReport> {
    let period = config.sim.control_period_s;
    opts.validate(period)?;
    let frames = (seconds * opts.fps).round() as usize;
    if frames == 0 {
        bail!(
            "--seconds = {seconds} at --fps = {}: not one frame to draw",
            opts.fps
        );
    }
    // Frame k shows time k / fps: the control step nearest to it.
    let wanted: Vec<usize> = (0..frames)
        .map(|k| (k as f64 / opts.fps / period).round() as usize)
        .collect();
    let t0 = Instant::now();
    let rec = record(spec, config, base, seconds, seed, &wanted)?;
    let simulate_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let label = match spec {
        ControllerSpec::Policy(p, _) => format!(
            "policy {}",
            p.file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned())
        ),
        other => other.label(),
    };
    let (gif_bytes, png_bytes) = draw_recording(&rec, config, opts, &label, base)?;
    let png = strip_path(out);
    write_atomic(out, &gif_bytes).with_context(|| format!("{}: cannot write", out.display()))?;
    write_atomic(&png, &png_bytes).with_context(|| format!("{}: cannot write", png.display()))?;
    Ok(RenderReport {
        gif: out.to_path_buf(),
        png,
        frames: rec.snapshots.len(),
        gif_bytes: gif_bytes.len(),
        simulate_s,
        draw_s: t1.elapsed().as_secs_f64(),
        summary: rec.summary,
    })
}

fn record(
    spec: &ControllerSpec,
    config: &SimConfig,
    base: usize,
    seconds: f64,
    seed: u64,
    wanted: &[usize],
) -> Result<Recording> {
    let mut snapshots = Vec::with_capacity(wanted.len());
    let mut coms = Vec::new();
    let summary =
        eval::run_from_base_observed(spec, config, base, seconds, seed, &mut |t, sim| {
            coms.push(sim.com());
            if wanted.get(snapshots.len()) == Some(&t) {
                snapshots.push(Snapshot {
                    step: t,
                    nodes: *sim.nodes(),
                    tensions: *sim.tensions(),
                });
            }
        })?;
    Ok(Recording {
        snapshots,
        coms,
        summary,
    })
}

/// Draws every frame (in parallel) and returns the GIF and the film strip PNG.
fn draw_recording(
    rec: &Recording,
    config: &SimConfig,
    opts: &RenderOptions,
    label: &str,
    base: usize,
) -> Result<(Vec<u8>, Vec<u8>)> {
    let n = rec.snapshots.len();
    let (w, h) = (opts.width, opts.height);
    let palette = encode::Palette::new(&scene::palette());
    let ground = ground::ground_boxes(&config.sim.terrain);
    let period = config.sim.control_period_s;
    let start = rec.coms[0];
    let delay_cs = (100.0 / opts.fps).round().clamp(1.0, f64::from(u16::MAX)) as u16;
    let strip_at: Vec<usize> = strip_indices(n);
    let draw_one = |k: usize, s: &Snapshot| -> Result<Vec<u8>> {
        let t = s.step as f64 * period;
        let com = rec.coms[s.step];
        let camera = Camera::for_mode(opts.camera, com, t, w, h);
        let distance: f64 = (0..3).map(|i| (com[i] - start[i]) * HEADING[i]).sum();
        let mut text = vec![
            format!("t = {t:.1} s"),
            format!("distance along +x = {distance:+.2} m"),
            format!("{label} · base {base}"),
        ];
        if k + 1 == n
            && let Some(why) = rec.summary.invalid
        {
            text.push(format!("rollout stopped: {}", why.describe()));
        }
        let view = scene::View {
            camera: &camera,
            nodes: &s.nodes,
            tensions: &s.tensions,
            rod_radius_m: config.robot.rod_radius_m,
            focus: [com[0], com[1], com[2]],
            trail: &rec.coms[..=s.step],
            ground: &ground,
            text: &text,
        };
        let mut buf = vec![0u8; (w * h * 3) as usize];
        scene::draw(&mut buf, w, h, &view)?;
        Ok(buf)
    };
    // Frames are drawn in parallel a chunk at a time (memory stays bounded for long rollouts);
    // each is then encoded against the one before it, which is why the chunk's last frame is kept.
    let mut frames = Vec::with_capacity(n);
    let mut cells = Vec::new();
    let mut previous: Option<Vec<u8>> = None;
    for (c, chunk) in rec.snapshots.chunks(CHUNK_FRAMES).enumerate() {
        let drawn: Vec<Vec<u8>> = chunk
            .par_iter()
            .enumerate()
            .map(|(i, s)| {
                let k = c * CHUNK_FRAMES + i;
                let rgb = draw_one(k, s)?;
                Ok((palette.indices(&rgb), strip_at.contains(&k).then_some(rgb)))
            })
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .map(|(ix, cell)| {
                cells.extend(cell);
                ix
            })
            .collect();
        frames.par_extend((0..drawn.len()).into_par_iter().map(|i| {
            let before = if i == 0 {
                previous.as_deref()
            } else {
                Some(&drawn[i - 1][..])
            };
            encode::gif_frame(&palette, &drawn[i], before, w as u16, h as u16, delay_cs)
        }));
        previous = drawn.into_iter().last();
    }
    let gif = encode::gif_bytes(&palette, w as u16, h as u16, &frames)?;
    let cells: Vec<(f64, Vec<u8>)> = strip_at
        .iter()
        .zip(cells)
        .map(|(&k, rgb)| (rec.snapshots[k].step as f64 * period, rgb))
        .collect();
    let (strip, sw, sh) = film_strip(&cells, w as usize, h as usize)?;
    let png = encode::png_bytes(&strip, sw as u32, sh as u32)?;
    Ok((gif, png))
}

/// Up to [`STRIP_FRAMES`] frame indices evenly spaced over `n` frames, first and last included.
fn strip_indices(n: usize) -> Vec<usize> {
    let m = n.min(STRIP_FRAMES);
    if m <= 1 {
        return (0..m).collect();
    }
    (0..m).map(|i| i * (n - 1) / (m - 1)).collect()
}

/// Size of a film strip of `cells` frames of `w` × `h` px: (columns, rows, scale divisor, width,
/// height).
fn strip_layout(cells: usize, w: usize, h: usize) -> (usize, usize, usize, usize, usize) {
    // Halve large frames so that the strip stays a reasonable picture.
    let scale = if w >= 320 { 2 } else { 1 };
    let (cw, ch) = (w / scale, h / scale + STRIP_LABEL_PX);
    let cols = cells.clamp(1, STRIP_COLUMNS);
    let rows = cells.div_ceil(cols).max(1);
    (cols, rows, scale, cols * cw, rows * ch)
}

/// The film strip: `cells` (time in s, RGB frame of `w` × `h`) in a grid, each under its time.
/// Returns the RGB buffer and its size (px).
fn film_strip(cells: &[(f64, Vec<u8>)], w: usize, h: usize) -> Result<(Vec<u8>, usize, usize)> {
    let (cols, _, scale, sw, sh) = strip_layout(cells.len(), w, h);
    let (cw, ch) = (w / scale, h / scale + STRIP_LABEL_PX);
    let mut out = vec![255u8; sw * sh * 3];
    for (i, (_, rgb)) in cells.iter().enumerate() {
        let (x0, y0) = ((i % cols) * cw, (i / cols) * ch + STRIP_LABEL_PX);
        for y in 0..h / scale {
            for x in 0..cw {
                // Box filter over scale × scale source pixels.
                let mut acc = [0u32; 3];
                for dy in 0..scale {
                    for dx in 0..scale {
                        let s = ((y * scale + dy) * w + x * scale + dx) * 3;
                        for c in 0..3 {
                            acc[c] += u32::from(rgb[s + c]);
                        }
                    }
                }
                let d = ((y0 + y) * sw + x0 + x) * 3;
                for c in 0..3 {
                    out[d + c] = (acc[c] / (scale * scale) as u32) as u8;
                }
            }
        }
    }
    let labels: Vec<(String, (i32, i32))> = cells
        .iter()
        .enumerate()
        .map(|(i, (t, _))| {
            let (x0, y0) = ((i % cols) * cw, (i / cols) * ch);
            (format!("t = {t:.1} s"), (x0 as i32 + 6, y0 as i32 + 3))
        })
        .collect();
    scene::draw_labels(&mut out, sw as u32, sh as u32, &labels)?;
    Ok((out, sw, sh))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strip_frames_are_evenly_spaced_with_both_ends() {
        assert_eq!(
            strip_indices(600),
            vec![0, 66, 133, 199, 266, 332, 399, 465, 532, 599]
        );
        assert_eq!(strip_indices(3), vec![0, 1, 2]);
        assert_eq!(strip_indices(1), vec![0]);
        assert!(strip_indices(0).is_empty());
    }

    #[test]
    fn strip_layout_is_a_grid_of_half_size_cells() {
        assert_eq!(strip_layout(10, 480, 360), (5, 2, 2, 1200, 2 * (180 + 20)));
        assert_eq!(strip_layout(3, 200, 100), (3, 1, 1, 600, 120));
    }

    #[test]
    fn options_are_checked_against_the_control_rate() {
        let ok = RenderOptions {
            camera: CameraMode::Follow,
            fps: 10.0,
            width: 480,
            height: 360,
        };
        assert!(ok.validate(0.1).is_ok());
        let e = RenderOptions {
            fps: 20.0,
            ..ok.clone()
        }
        .validate(0.1)
        .unwrap_err();
        assert!(e.to_string().contains("--fps = 20"), "{e}");
        let e = RenderOptions {
            width: 0,
            ..ok.clone()
        }
        .validate(0.1)
        .unwrap_err();
        assert!(e.to_string().contains("--width = 0"), "{e}");
    }
}
