//! `render`: an animated GIF and a PNG film strip of one rollout.

use super::sim::RunArgs;
use crate::render::{self, RenderOptions, camera::CameraMode};
use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;
use tt4_shared::geometry::CLOSED_FACES;

#[derive(Args)]
pub struct RenderArgs {
    /// The controller, the rollout's length, terrain, seed and parameters, as for `sim`.
    #[command(flatten)]
    run: RunArgs,
    /// Closed base face to start on (0, 2, 5, 7, 8, 10, 13, 15).
    #[arg(long, default_value_t = 0)]
    base: usize,
    /// follow (behind and beside the robot) or orbit (circling it).
    #[arg(long, default_value = "follow")]
    camera: String,
    /// Frames per second, at most the control rate (default: the control rate, one frame per step).
    #[arg(long, allow_negative_numbers = true)]
    fps: Option<f64>,
    /// Frame width (px).
    #[arg(long, default_value_t = 480)]
    width: u32,
    /// Frame height (px).
    #[arg(long, default_value_t = 360)]
    height: u32,
    /// The GIF to write (`FILE.gif`); the film strip goes beside it as `FILE.png`.
    #[arg(long)]
    out: PathBuf,
}

pub fn render(a: RenderArgs) -> Result<()> {
    let (spec, config) = a.run.resolve()?;
    if !CLOSED_FACES.contains(&a.base) {
        bail!(
            "--base = {}: must be a closed face, one of {CLOSED_FACES:?}",
            a.base
        );
    }
    if a.out.extension().and_then(|e| e.to_str()) != Some("gif") {
        bail!("--out = {}: must end in .gif", a.out.display());
    }
    let camera: CameraMode = a.camera.parse().map_err(anyhow::Error::msg)?;
    let opts = RenderOptions {
        camera,
        fps: a.fps.unwrap_or(1.0 / config.sim.control_period_s),
        width: a.width,
        height: a.height,
    };
    opts.validate(config.sim.control_period_s)?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| {
            anyhow::anyhow!("--out = {}: cannot create its folder: {e}", a.out.display())
        })?;
    }
    let r = render::render(
        &spec,
        &config,
        a.base,
        a.run.seconds,
        a.run.seed,
        &opts,
        &a.out,
    )?;
    println!(
        "{} from base {} for {} s: {:.3} m along the heading; {} frames of {}×{} px",
        spec.label(),
        a.base,
        a.run.seconds,
        r.summary.distance_m,
        r.frames,
        a.width,
        a.height
    );
    println!(
        "wrote {} ({} kB) and {}; rollout {:.2} s, drawing and encoding {:.2} s",
        r.gif.display(),
        r.gif_bytes / 1000,
        r.png.display(),
        r.simulate_s,
        r.draw_s
    );
    if let Some(i) = r.summary.invalid {
        println!(
            "rollout invalid after {} steps: {}",
            r.summary.steps,
            i.describe()
        );
    }
    Ok(())
}
