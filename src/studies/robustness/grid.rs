//! The study's grid of cells: each a key, a name and the ranges its robots are drawn from, in a
//! fixed order (a cell's robots are seeded by its place), and the keys `--cells` selects.

use anyhow::{Result, bail};
use tt4_shared::randomization::RandomizationConfig;

/// The cells of the sim-to-real bar: ≥ 70 % of nominal on the worst draw of each.
pub(super) const BAR: [&str; 4] = ["lat100", "spread20", "asym5", "three"];

/// The keys `--cells` selects, or an error naming the unknown one.
pub(super) fn selected(cells: &[String]) -> Result<Option<Vec<&'static str>>> {
    if cells.is_empty() {
        return Ok(None);
    }
    let keys: Vec<&'static str> = grid().iter().map(|c| c.0).collect();
    let mut chosen = vec!["nominal"];
    for c in cells {
        let add: Vec<&'static str> = match c.as_str() {
            "bar" => BAR.to_vec(),
            k => match keys.iter().find(|&&key| key == k) {
                Some(&key) => vec![key],
                None => bail!(
                    "--cells: unknown cell {k:?}; the keys are {}, bar",
                    keys.join(", ")
                ),
            },
        };
        for k in add {
            if !chosen.contains(&k) {
                chosen.push(k);
            }
        }
    }
    Ok(Some(chosen))
}

/// The cells of the grid: a key, a name and the ranges its robots are drawn from.
pub(super) fn grid() -> Vec<(&'static str, &'static str, RandomizationConfig)> {
    let off = RandomizationConfig::default;
    let latency = |ms: f64| RandomizationConfig {
        latency_ms: [ms, ms],
        ..off()
    };
    let spread = |s: f64| RandomizationConfig {
        motor_spread: s,
        ..off()
    };
    let asymmetry = |a: f64| RandomizationConfig {
        asymmetry: a,
        ..off()
    };
    let three = RandomizationConfig {
        latency_ms: [100.0, 100.0],
        motor_spread: 0.2,
        asymmetry: 0.05,
        ..off()
    };
    let worst = RandomizationConfig {
        latency_ms: [200.0, 200.0],
        motor_spread: 0.2,
        asymmetry: 0.05,
        rod_mass: 0.1,
        friction: Some([0.5, 0.5]),
        ..off()
    };
    vec![
        ("nominal", "nominal", off()),
        ("lat50", "latency 50 ms", latency(50.0)),
        ("lat100", "latency 100 ms", latency(100.0)),
        ("lat200", "latency 200 ms", latency(200.0)),
        ("spread10", "motor spread ±10 %", spread(0.1)),
        ("spread20", "motor spread ±20 %", spread(0.2)),
        ("asym2", "asymmetry 2 %", asymmetry(0.02)),
        ("asym5", "asymmetry 5 %", asymmetry(0.05)),
        (
            "mass10",
            "rod mass ±10 %",
            RandomizationConfig {
                rod_mass: 0.1,
                ..off()
            },
        ),
        (
            "mu05",
            "friction 0.5",
            RandomizationConfig {
                friction: Some([0.5, 0.5]),
                ..off()
            },
        ),
        ("three", "100 ms + ±20 % + 5 %", three),
        ("worst", "worst: 200 ms + ±20 % + 5 % + mass + μ 0.5", worst),
        // Near-nominal: cables off by at most 3 mm. How far this already moves the distance is
        // how much of every share above is the nominal robot's luck rather than robustness.
        // Appended after the cells above, as every new cell is, because a cell's draws are
        // seeded by its place in the grid: the cells before it keep their robots.
        ("asym05", "asymmetry 0.5 %", asymmetry(0.005)),
        // Accelerometer zero offsets: ±0.3 m/s² (≈ 30 mg) is within the initial tolerance of
        // common MEMS parts (MPU-6050 product specification: ±50 mg on X and Y). They tilt
        // every reading the policy and the calibration see.
        (
            "imu03",
            "IMU bias ±0.3 m/s²",
            RandomizationConfig {
                sensor_bias: 0.3,
                ..off()
            },
        ),
    ]
}
