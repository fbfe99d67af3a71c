//! A robot from its description file, through the real binary: the TT-4 files give the embedded
//! defaults' configuration exactly, and a description that cannot stand is refused before
//! anything starts, naming the file and the field, with nothing written.

use std::path::Path;

#[allow(dead_code)]
mod common;

fn robot_file(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("robots")
        .join(name)
        .display()
        .to_string()
}

#[test]
fn the_tt4_hardware_file_is_the_embedded_defaults_robot() {
    let defaults = common::run_ok(common::up(&["--print-config"]));
    let hardware = robot_file("tt4-hardware.toml");
    let from_file = common::run_ok(common::up(&["--print-config", "--robot", &hardware]));
    assert_eq!(from_file.stdout, defaults.stdout);
    // The nominal model's window is the only difference from the hardware's.
    let nominal = robot_file("tt4.toml");
    let out = common::run_ok(common::up(&["--print-config", "--robot", &nominal]));
    let text = String::from_utf8_lossy(&out.stdout);
    let table: toml::Table = toml::from_str(&text).unwrap();
    let robot = &table["sim"]["robot"];
    assert_eq!(robot["rest_length_min_m"].as_float(), Some(0.01));
    assert_eq!(robot["rest_length_max_m"].as_float(), Some(0.70));
}

/// `up --robot` on `robots/tt4.toml` edited by `edit` fails before anything is written, and
/// its error holds every one of `want`.
fn refused(name: &str, edit: impl Fn(String) -> String, want: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(robot_file("tt4.toml")).unwrap();
    let file = tmp.path().join(name);
    std::fs::write(&file, edit(text)).unwrap();
    let run = tmp.path().join("run");
    let out = common::up(&["--workers", "1", "--no-eval"])
        .arg("--robot")
        .arg(&file)
        .arg("--run-dir")
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    for w in [name].iter().chain(want) {
        assert!(err.contains(w), "{w:?} in {err}");
    }
    assert!(!run.exists(), "nothing is written");
}

#[test]
fn a_description_that_cannot_stand_is_refused_before_anything_is_written() {
    refused(
        "bad.toml",
        |t| t.replacen("    [7, 11],\n", "    [7, 12],\n", 1),
        &["cables[0].members[23] = [7, 12]"],
    );
}

/// Cables too weak to hold the rods up: the structure lies flat when settled, and `up` says so
/// with what it measured.
#[test]
fn a_robot_that_collapses_when_settled_is_refused_with_its_figures() {
    refused(
        "weak.toml",
        |t| {
            t.replacen("stiffness_n_per_m = 515.0", "stiffness_n_per_m = 5.0", 1)
                .replacen("pretension_n = 17.5", "pretension_n = 0.05", 1)
        },
        &[
            "stiffness_n_per_m = 5",
            "collapses when settled",
            "CoM",
            "tensions",
        ],
    );
}

#[test]
fn a_configuration_names_its_robot_file_relative_to_itself() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::copy(robot_file("tt4.toml"), tmp.path().join("mine.toml")).unwrap();
    let cfg = tmp.path().join("train.toml");
    // [sim.robot] in the same file still overrides the description.
    std::fs::write(
        &cfg,
        "[robot]\nfile = \"mine.toml\"\n\n[sim.robot]\nrod_mass_kg = 0.5\n",
    )
    .unwrap();
    let mut print = common::up(&["--print-config"]);
    print.arg("--config").arg(&cfg);
    let out = common::run_ok(print);
    let table: toml::Table = toml::from_str(&String::from_utf8_lossy(&out.stdout)).unwrap();
    let robot = &table["sim"]["robot"];
    assert_eq!(robot["rest_length_min_m"].as_float(), Some(0.01));
    assert_eq!(robot["rod_mass_kg"].as_float(), Some(0.5));
    assert!(
        table.get("robot").is_none(),
        "the manifest keeps the parameters, not the path"
    );
    std::fs::write(&cfg, "[robot]\nfile = \"missing.toml\"\n").unwrap();
    let out = common::up(&["--print-config"])
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("train.toml") && err.contains("robot.file = missing.toml"),
        "{err}"
    );
}
