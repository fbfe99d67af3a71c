//! `calibrate`: the cable offsets of a robot from its readings at rest on the eight closed faces
//! (`gateway --controller rest --face F --readings FILE`, once per face), as the calibration file
//! `gateway --calibration` corrects its commands by (`tt4_shared::calibration`).

use super::gateway::read_json;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::PathBuf;
use tt4_shared::calibration::{Calibrator, FitCheck, StaticReadings};
use tt4_shared::run::write_atomic;

#[derive(Args)]
pub struct CalibrateArgs {
    /// The readings of the eight closed faces.
    #[arg(long)]
    readings: PathBuf,
    /// Where to write the calibration (JSON: `rest_offset_m`, one per cable).
    #[arg(long)]
    out: PathBuf,
    /// Robot parameters (`[sim.robot]`, `[sim.sim]`), in the layout of `up --config`: the model
    /// the offsets are estimated on.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Fit the 24 cable offsets alone, the IMUs taken as unbiased (what `study robustness
    /// --calibrate` fits); by default the six IMU biases are fitted with them.
    #[arg(long)]
    offsets_only: bool,
    /// Write the calibration even when it explains nothing of the readings (a residual more
    /// than 1 m/s² beyond three times their noise: a face misread, an IMU wired otherwise),
    /// which is refused.
    #[arg(long)]
    accept_residual: bool,
}

pub fn calibrate(a: CalibrateArgs) -> Result<()> {
    let sim = super::sim_config(a.config.as_deref(), None, None)?;
    let readings: StaticReadings = read_json(&a.readings)?;
    let calibrator = Calibrator::new(&sim, readings.command_m)?;
    let calibration = if a.offsets_only {
        calibrator.estimate(&readings)
    } else {
        calibrator.estimate_with_imu_bias(&readings)
    }
    .with_context(|| a.readings.display().to_string())?;
    let (residual, fitted) = calibrator.residual_rms(&readings, &calibration)?;
    let noise = readings.reading_noise_m_per_s2();
    let noise_words = match noise {
        Some(n) => format!("their noise {n:.3} m/s²"),
        None => format!(
            "their noise unknown (faces {:?} were read without their frames' spread: read them \
             again to know it)",
            readings.faces_without_spread()
        ),
    };
    let check = FitCheck::of(residual, noise.unwrap_or(0.0));
    if check == FitCheck::Unexplained && !a.accept_residual {
        bail!(
            "{}: the readings are fitted to {residual:.3} m/s² RMS, {noise_words}: the estimate \
             explains nothing of them (a face misread or put on another face, an IMU wired or \
             mounted otherwise); nothing written to {}. Read the faces again, or write it anyway \
             with --accept-residual",
            a.readings.display(),
            a.out.display()
        );
    }
    let json = serde_json::to_string_pretty(&calibration)?;
    write_atomic(&a.out, json.as_bytes())
        .with_context(|| format!("{}: cannot write", a.out.display()))?;
    let offsets = &calibration.rest_offset_m;
    let rms = (offsets.iter().map(|o| o * o).sum::<f64>() / offsets.len() as f64).sqrt();
    let max = offsets.iter().fold(0.0_f64, |m, o| m.max(o.abs()));
    let bias: Vec<String> = calibration
        .imu_bias_m_per_s2
        .iter()
        .map(|b| format!("{b:+.3}"))
        .collect();
    println!(
        "cable offsets {:.1} mm RMS, {:.1} mm at most, IMU biases [{}] m/s², written to {}; the \
         {fitted} readings fitted to {residual:.3} m/s² RMS, {noise_words}",
        1e3 * rms,
        1e3 * max,
        bias.join(", "),
        a.out.display()
    );
    match check {
        FitCheck::Explained => {}
        FitCheck::Suspect => eprintln!(
            "warning: {}: a residual of {residual:.3} m/s² is well above the readings' noise: \
             the robot differs from the model in more than its cable offsets and IMU biases \
             (rod masses, stiffness, a loose cable), and the offsets may carry some of that; \
             check the robot and the faces read",
            a.readings.display()
        ),
        FitCheck::Unexplained => eprintln!(
            "warning: {}: a residual of {residual:.3} m/s² — the estimate explains nothing of \
             the readings and was written only because --accept-residual asked for it",
            a.readings.display()
        ),
    }
    Ok(())
}
