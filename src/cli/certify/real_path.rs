//! `certify --real-path`: the certificate's robots driven through the real processes, as a
//! robot is. For every robot, `emulate-robot --seed S` (the same body as the in-process robot,
//! [`certificate::robot_seed`]) is read at rest on each closed face by `gateway --controller
//! rest` (ten times faster than real time: the robot stands still), `calibrate` fits its offsets
//! and IMU biases, and `gateway --policy --calibration` drives it for 60 s in real time over the
//! HMAC link, the cell's 100 ms as 50 ms each way on the link. Several robots run at once (the
//! processes mostly wait). Each run is then set beside the in-process run of the same robot and
//! base (the action noise is the gateway's own stream, so a pair agrees only as two repeats of
//! one robot do: the comparison is of distributions, run for run only in which runs fall low).

use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;
use tt4_hw_gateway::emulator::RobotFile;
use tt4_shared::certificate::{self, RunRecord};
use tt4_shared::geometry::CLOSED_FACES;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::RandomizationConfig;

/// One robot's run through the real processes.
#[derive(Clone, Debug, Serialize)]
pub struct RealRun {
    pub cell: usize,
    pub robot: usize,
    pub base: usize,
    pub distance_m: f64,
    /// Frame read → command acting, median and p99 (ms of robot time).
    pub control_delay_p50_ms: f64,
    pub control_delay_p99_ms: f64,
    pub faces: usize,
}

/// What the real path needs to know.
pub struct RealPath<'a> {
    pub exe: PathBuf,
    pub policy: &'a Path,
    pub sim: &'a SimConfig,
    pub run_seed: u64,
    pub robots_per_cell: usize,
    pub bases: &'a [usize],
    pub seconds: f64,
    /// The gateway's `--action-noise` (units of the policy's σ), the in-process runs' own.
    pub action_noise: f64,
    /// The gateway's `--target-speed-share`, where `certify` was given one.
    pub target_speed_share: Option<f64>,
    pub pairs: usize,
    pub work: &'a Path,
}

impl RealPath<'_> {
    /// Every (cell, robot) through calibration, then every base; results in job order.
    pub fn run(&self) -> Result<Vec<RealRun>> {
        let key = self.work.join("link.key");
        if !key.exists() {
            let out = Command::new(&self.exe).arg("keygen").arg(&key).output()?;
            if !out.status.success() {
                bail!("keygen: {}", String::from_utf8_lossy(&out.stderr));
            }
        }
        let cells = certificate::bar_cells();
        let robots: Vec<(usize, usize)> = (0..cells.len())
            .flat_map(|c| (0..self.robots_per_cell).map(move |k| (c, k)))
            .collect();
        let next = AtomicUsize::new(0);
        let results = Mutex::new(Vec::new());
        let failure = Mutex::new(None);
        std::thread::scope(|s| {
            for _ in 0..self.pairs.max(1) {
                s.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&(c, k)) = robots.get(i) else { return };
                        match self.robot(c, k, &cells[c].2, &key) {
                            Ok(runs) => results.lock().unwrap().extend(runs),
                            Err(e) => {
                                *failure.lock().unwrap() = Some(e);
                                next.store(robots.len(), Ordering::Relaxed);
                                return;
                            }
                        }
                    }
                });
            }
        });
        if let Some(e) = failure.into_inner().unwrap() {
            return Err(e);
        }
        let mut runs = results.into_inner().unwrap();
        runs.sort_by_key(|r| (r.cell, r.robot, r.base));
        Ok(runs)
    }

    /// Robot `k` of cell `c`: calibrated, then driven from every base.
    fn robot(
        &self,
        c: usize,
        k: usize,
        ranges: &RandomizationConfig,
        key: &Path,
    ) -> Result<Vec<RealRun>> {
        let dir = self.work.join(format!("cell{c}-robot{k}"));
        std::fs::create_dir_all(&dir)?;
        // The robot's body from the cell; its delay on the link instead of inside it.
        let link_ms = ranges.latency_ms[0] / 2.0;
        let body = RandomizationConfig {
            latency_ms: [0.0, 0.0],
            latency_jitter_ms: 0.0,
            latency_spike: 0.0,
            latency_spike_ms: [0.0, 0.0],
            ..ranges.clone()
        };
        let file = RobotFile {
            sim: self.sim.clone(),
            randomization: body,
        };
        let robot_toml = dir.join("robot.toml");
        std::fs::write(&robot_toml, toml::to_string(&file)?)?;
        let seed = certificate::robot_seed(self.run_seed, c, k).to_string();
        let readings = dir.join("readings.json");
        let _ = std::fs::remove_file(&readings);
        for face in CLOSED_FACES {
            let face = face.to_string();
            let emulator = [
                "--seed",
                &seed,
                "--base",
                &face,
                "--period-ms",
                "10",
                "--seconds",
                "6",
            ];
            let gateway = [
                "--controller",
                "rest",
                "--face",
                &face,
                "--readings",
                path(&readings)?,
                "--period-ms",
                "10",
            ];
            self.pair(key, &robot_toml, &emulator, &gateway, 0.0)
                .with_context(|| format!("cell {c} robot {k}: reading face {face}"))?;
        }
        let cal = dir.join("cal.json");
        let out = Command::new(&self.exe)
            .args([
                "calibrate",
                "--readings",
                path(&readings)?,
                "--out",
                path(&cal)?,
            ])
            .arg("--accept-residual")
            .output()?;
        if !out.status.success() {
            bail!(
                "cell {c} robot {k}: calibrate: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let cycles = ((self.seconds / self.sim.sim.control_period_s).round() as u64).to_string();
        let emulator_seconds = (self.seconds + 3.0).to_string();
        let action_noise = self.action_noise.to_string();
        let share = self.target_speed_share.map(|s| s.to_string());
        let mut runs = Vec::new();
        for &base in self.bases {
            let b = base.to_string();
            // The gateway draws its action noise from a stream of its own; one per run.
            let noise =
                tt4_shared::seed::rollout_seed(self.run_seed, c as u64, k as u64, base as u64)
                    .to_string();
            let emulator = [
                "--seed",
                &seed,
                "--base",
                &b,
                "--seconds",
                &emulator_seconds,
            ];
            let mut gateway = vec![
                "--policy",
                path(self.policy)?,
                "--calibration",
                path(&cal)?,
                "--cycles",
                &cycles,
                "--noise-seed",
                &noise,
                "--action-noise",
                &action_noise,
            ];
            if let Some(share) = &share {
                gateway.extend(["--target-speed-share", share]);
            }
            let report = self
                .pair(key, &robot_toml, &emulator, &gateway, link_ms)
                .with_context(|| format!("cell {c} robot {k}: base {base}"))?;
            let ms = |f: &str| report["control_delay"][f].as_f64().unwrap_or(f64::NAN) / 1e3;
            runs.push(RealRun {
                cell: c,
                robot: k,
                base,
                distance_m: report["distance_m"].as_f64().unwrap_or(f64::NAN),
                control_delay_p50_ms: ms("p50_us"),
                control_delay_p99_ms: ms("p99_us"),
                faces: report["faces"].as_array().map_or(0, Vec::len),
            });
        }
        Ok(runs)
    }

    /// `emulate-robot` on a free loopback port with `emulator_args` and `link_ms` each way,
    /// beside one `gateway` run with `gateway_args`; the emulator's JSON report.
    fn pair(
        &self,
        key: &Path,
        robot: &Path,
        emulator_args: &[&str],
        gateway_args: &[&str],
        link_ms: f64,
    ) -> Result<serde_json::Value> {
        for _attempt in 0..3 {
            let port = std::net::UdpSocket::bind("127.0.0.1:0")?
                .local_addr()?
                .port();
            let listen = format!("127.0.0.1:{port}");
            let mut emulator = Command::new(&self.exe)
                .args(["emulate-robot", "--listen", &listen, "--key", path(key)?])
                .args(["--config", path(robot)?, "--json"])
                .args(["--latency-ms", &link_ms.to_string()])
                .args(emulator_args)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()?;
            std::thread::sleep(Duration::from_millis(300));
            if emulator.try_wait()?.is_some() {
                continue; // the port was taken meanwhile
            }
            let gateway = Command::new(&self.exe)
                .args(["gateway", "--robot", &format!("udp://{listen}")])
                .args(["--key", path(key)?, "--config", path(robot)?])
                .args(gateway_args)
                .output()?;
            if !gateway.status.success() {
                let _ = emulator.kill();
                bail!("gateway: {}", String::from_utf8_lossy(&gateway.stderr));
            }
            let out = emulator.wait_with_output()?;
            if !out.status.success() {
                bail!("emulate-robot: {}", String::from_utf8_lossy(&out.stderr));
            }
            return serde_json::from_slice(&out.stdout).context("emulate-robot's JSON report");
        }
        bail!("no free loopback port for the emulated robot after 3 attempts")
    }
}

fn path(p: &Path) -> Result<&str> {
    p.to_str()
        .with_context(|| format!("{}: not a UTF-8 path", p.display()))
}

/// Per cell: the real runs beside the in-process runs of the same robots, bases and noise seed.
pub fn compare(real: &[RealRun], in_process: &[RunRecord], nominal_m: f64) -> String {
    let cells = certificate::bar_cells();
    let mut md = String::from(
        "| cell | runs | below 70 % in process | below 70 % real | same runs below | median in \
         process | median real | control delay real p50 / p99 (ms) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (c, (_, name, _)) in cells.iter().enumerate() {
        let pairs: Vec<(f64, f64, &RealRun)> = real
            .iter()
            .filter(|r| r.cell == c)
            .filter_map(|r| {
                let sim = in_process.iter().find(|p| {
                    p.cell == Some(c) && p.robot == r.robot && p.base == r.base && p.run == 0
                })?;
                Some((sim.distance_m, r.distance_m, r))
            })
            .collect();
        let low = |d: f64| d < 0.7 * nominal_m;
        let below_sim = pairs.iter().filter(|p| low(p.0)).count();
        let below_real = pairs.iter().filter(|p| low(p.1)).count();
        let same = pairs.iter().filter(|p| low(p.0) && low(p.1)).count();
        let median = |f: &dyn Fn(&(f64, f64, &RealRun)) -> f64| {
            let mut v: Vec<f64> = pairs.iter().map(f).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).map_or(0.0, |m| 100.0 * m / nominal_m)
        };
        let delays: Vec<f64> = pairs.iter().map(|p| p.2.control_delay_p50_ms).collect();
        let p99: Vec<f64> = pairs.iter().map(|p| p.2.control_delay_p99_ms).collect();
        md.push_str(&format!(
            "| {name} | {} | {below_sim} | {below_real} | {same} | {:.0} % | {:.0} % | {:.0} / {:.0} |\n",
            pairs.len(),
            median(&|p| p.0),
            median(&|p| p.1),
            mean(&delays),
            p99.iter().copied().fold(0.0, f64::max)
        ));
    }
    md
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}
