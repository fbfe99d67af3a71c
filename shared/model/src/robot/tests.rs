use super::*;

const TT4: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../robots/tt4.toml"
));
const TT4_HARDWARE: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../robots/tt4-hardware.toml"
));

#[test]
fn the_tt4_files_are_the_presets_value_for_value() {
    let nominal = RobotDescription::from_toml_str(TT4).unwrap();
    assert_eq!(nominal.tt4_params().unwrap(), RobotParams::tt4_nominal());
    let hardware = RobotDescription::from_toml_str(TT4_HARDWARE).unwrap();
    assert_eq!(hardware.tt4_params().unwrap(), RobotParams::tt4_hardware());
    assert_eq!(hardware.name, "tt4-hardware");
}

/// The TT-4 file with `from` replaced by `to` (which must occur once).
fn edited(from: &str, to: &str) -> String {
    assert_eq!(
        TT4.matches(from).count(),
        1,
        "{from:?} occurs once in robots/tt4.toml"
    );
    TT4.replacen(from, to, 1)
}

#[test]
fn a_description_that_cannot_stand_is_refused_naming_the_field() {
    let cases = [
        // A field the format does not know.
        (
            edited("mass_kg = 0.45", "mass_kg = 0.45\ncolour = 3"),
            "colour",
        ),
        // A cable on a node that does not exist.
        (
            edited("    [7, 11],\n", "    [7, 12],\n"),
            "cables[0].members[23]",
        ),
        // A rod on a node that does not exist.
        (edited("[9, 10]]", "[9, 13]]"), "rods.members[5]"),
        // The same cable twice.
        (
            edited("    [7, 11],\n", "    [7, 8],\n"),
            "cables[0].members[23]",
        ),
        // A cable along a rod.
        (
            edited("    [0, 4],\n", "    [1, 0],\n"),
            "cables[0].members[0]",
        ),
        // A cable from a node to itself.
        (
            edited("    [0, 5],\n", "    [5, 5],\n"),
            "cables[0].members[1]",
        ),
        // A node that ends two rods, another none.
        (
            edited("[9, 10]]", "[9, 4]]"),
            "rods.members = 4: node 4 ends 2 rods",
        ),
        // An accelerometer on a rod that does not exist.
        (
            edited("imu_rods = [0, 1, 2, 3, 4, 5]", "imu_rods = [0, 1, 6]"),
            "sensors.imu_rods[2]",
        ),
        // A motor window that does not contain the cables' rest length (0.587 m).
        (
            edited("rest_length_max_m = 0.70", "rest_length_max_m = 0.55"),
            "cables.pretension_n",
        ),
        // An inverted window.
        (
            edited("rest_length_min_m = 0.01", "rest_length_min_m = 0.9"),
            "motors.rest_length_min_m",
        ),
        // A negative stiffness.
        (
            edited("stiffness_n_per_m = 515.0", "stiffness_n_per_m = -515.0"),
            "cables[0].stiffness_n_per_m",
        ),
        // A generator the simulator does not know.
        (
            edited("generator = \"six-bar\"", "generator = \"twelve-bar\""),
            "nodes.generator",
        ),
        // Nothing actuated.
        (edited("actuated = true", "actuated = false"), "cables"),
        // A node held by one cable: the last four cables of node 11 removed but one.
        (
            edited("    [4, 11],\n", "")
                .replace("    [7, 11],\n", "")
                .replace("    [3, 11],\n", ""),
            "cables",
        ),
    ];
    for (text, field) in cases {
        let err = RobotDescription::from_toml_str(&text).expect_err(field);
        assert!(err.contains(field), "{field}: {err}");
    }
}

#[test]
fn a_description_of_another_structure_is_refused_by_the_tt4_simulator_naming_the_field() {
    // Two cable sets: a valid description, not the TT-4's.
    let text = edited("    [7, 8],\n    [7, 11],\n", "")
        + "\n[[cables]]\nmembers = [[7, 8], [7, 11]]\nstiffness_n_per_m = 300.0\n\
           damping_ns_per_m = 10.0\npretension_n = 10.0\nanchor_radius_m = 0.008\n\
           actuated = false\n";
    let d = RobotDescription::from_toml_str(&text).unwrap();
    let e = d.tt4_params().unwrap_err().to_string();
    assert!(e.starts_with("cables = 2 sets"), "{e}");
    let fewer = edited("imu_rods = [0, 1, 2, 3, 4, 5]", "imu_rods = [0, 2, 4]");
    let e = RobotDescription::from_toml_str(&fewer)
        .unwrap()
        .tt4_params()
        .unwrap_err();
    assert_eq!(e.field, "sensors");
}
