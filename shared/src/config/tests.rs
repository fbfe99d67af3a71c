use super::*;

fn parse(text: &str) -> Result<TrainConfig, ConfigError> {
    TrainConfig::from_toml_str(text, Path::new("train.toml"))
}

#[test]
fn defaults_are_valid_and_follow_the_paper() {
    let c = TrainConfig::default();
    c.validate().unwrap();
    assert_eq!((c.horizon, c.samples_per_condition), (50, 20));
    // The six belt bases, reset and "continue from the previous state".
    assert_eq!(&c.conditions[..6], &BELT[..]);
    assert_eq!(&c.conditions[6..], &BELT[..]);
    assert_eq!(c.warmup_steps, [0, 0, 0, 0, 0, 0, 50, 50, 50, 50, 50, 50]);
    assert_eq!(c.hidden, vec![128, 128, 128]);
    assert_eq!(c.algorithm, Algorithm::Mdgps);
    assert!(c.sample_on_policy);
    // Deployable: the robot's own sensors, inside its motors' window.
    assert_eq!(c.obs_space.name(), "acc6");
    let r = &c.sim.robot;
    assert_eq!((r.rest_length_min_m, r.rest_length_max_m), (0.50, 0.66));
}

#[test]
fn defaults_round_trip_through_toml() {
    let c = TrainConfig::default();
    assert_eq!(parse(&c.to_toml()).unwrap(), c);
    // Trained on robots that are not the model (docs/results/sim-to-real.md, "Randomization on
    // by default").
    let d = &c.randomization;
    assert_eq!(
        (d.asymmetry, d.motor_spread, d.latency_ms),
        (0.05, 0.2, [0.0, 150.0])
    );
    // A [randomization] table that names one range keeps the others.
    let one = parse("[randomization]\nlatency_ms = [0.0, 50.0]\n").unwrap();
    assert_eq!(one.randomization.latency_ms, [0.0, 50.0]);
    assert_eq!(one.randomization.asymmetry, 0.05);
    let mut r = c.clone();
    r.randomization.friction = Some([0.7, 1.1]);
    r.randomization.latency_ms = [10.0, 40.0];
    assert_eq!(parse(&r.to_toml()).unwrap(), r);
}

#[test]
fn nested_tables_override_single_fields() {
    let c = parse(
        "algorithm = \"pigps\"\nconditions = [0, 2]\nwarmup_steps = []\n[c_step]\nkl_step = 0.5\n\
         step_rule = \"monte_carlo\"\n[dynamics.prior]\nmax_clusters = 8\n\
         [pi2]\ntemperature = { fixed = 2.0 }\nfeedback = \"zero\"\n[sim.robot]\nrod_mass_kg = 0.5\n",
    )
    .unwrap();
    assert_eq!(c.algorithm, Algorithm::Pigps);
    assert_eq!(c.conditions, vec![0, 2]);
    assert_eq!(c.c_step.kl_step, 0.5);
    assert_eq!(c.c_step.step_rule, StepRule::MonteCarlo);
    assert_eq!(c.c_step.max_iterations, 50);
    assert_eq!(c.dynamics.prior.max_clusters, 8);
    assert_eq!(c.pi2.temperature, Pi2Temperature::Fixed(2.0));
    assert_eq!(c.pi2.feedback, Pi2Feedback::Zero);
    assert_eq!(c.pi2.kl_threshold, 1.0);
    assert_eq!(c.sim.robot.rod_mass_kg, 0.5);
    assert_eq!(c.horizon, 50);
    // The fields a table leaves out keep the embedded defaults, not their type's: the hardware
    // window, the dynamics prior's 5 trajectories, the C-step's step_mult ≥ 0.5.
    let d = TrainConfig::default();
    let r = &c.sim.robot;
    assert_eq!((r.rest_length_min_m, r.rest_length_max_m), (0.50, 0.66));
    assert_eq!(c.dynamics.prior.max_samples, d.dynamics.prior.max_samples);
    assert_ne!(
        d.dynamics.prior.max_samples,
        PriorParams::default().max_samples
    );
    assert_eq!(c.c_step.min_step_mult, d.c_step.min_step_mult);
    assert_ne!(d.c_step.min_step_mult, CStepParams::default().min_step_mult);
}

#[test]
fn errors_name_the_file_the_field_and_the_value() {
    let cases = [
        ("horizon = 1\n", "horizon"),
        ("conditions = [3]\n", "conditions = 3"),
        ("obs_space = \"sonar\"\n", "obs_space = sonar"),
        ("[c_step]\nkl_step = -1.0\n", "c_step.kl_step = -1"),
        ("[s_step]\nbeta1 = 1.5\n", "s_step.beta1 = 1.5"),
        (
            "[dynamics.prior]\nmax_clusters = 1\n",
            "dynamics.prior.max_clusters = 1",
        ),
        ("[sim.sim]\ndt_s = 0.0\n", "sim.sim.dt_s = 0"),
        ("hidden = []\n", "hidden"),
        (
            "[randomization]\nmotor_spread = -0.2\n",
            "randomization.motor_spread = -0.2",
        ),
        (
            "[randomization]\nlatency_ms = [50.0, 10.0]\n",
            "randomization.latency_ms = [50, 10]: min must not exceed max",
        ),
        (
            "algorithm = \"pigps\"\n[dynamics]\nprevious_command = true\n",
            "dynamics.previous_command = true: needs algorithm = \"mdgps\"",
        ),
        (
            "[c_step]\nworst_fraction = 0.0\n",
            "c_step.worst_fraction = 0: must be in (0, 1]",
        ),
        (
            "algorithm = \"pigps\"\n[c_step]\nworst_fraction = 0.5\n",
            "c_step.worst_fraction = 0.5: needs algorithm = \"mdgps\"",
        ),
        (
            "horizon = 20\n[randomization]\nlatency_ms = [0.0, 2500.0]\n",
            "randomization.latency_ms = [0, 2500]: must be shorter than the horizon (2000 ms)",
        ),
        (
            "[deployment]\ntarget_speed_share = 5.0\n",
            "deployment.target_speed_share = 5: must be 0 (no limit) or in (0, 4]",
        ),
    ];
    for (text, want) in cases {
        let e = parse(text).unwrap_err().to_string();
        assert!(
            e.starts_with("train.toml: ") && e.contains(want),
            "{text:?}: {e}"
        );
    }
    let e = parse("kl_stepp = 1.0\n").unwrap_err().to_string();
    assert!(e.contains("train.toml") && e.contains("kl_stepp"), "{e}");
    let e = parse("[s_step]\nlr = 1.0\n").unwrap_err().to_string();
    assert!(e.contains("lr"), "{e}");
    let missing = Path::new("/nonexistent/train.toml");
    let e = TrainConfig::from_toml_file(missing)
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/train.toml"), "{e}");
}

#[test]
fn an_error_quotes_a_huge_value_by_its_start_and_its_size() {
    let huge = "x".repeat(10 << 20);
    for (text, field) in [
        (format!("algorithm = \"{huge}\"\n"), "algorithm"),
        (format!("obs_space = \"{huge}\"\n"), "obs_space"),
        (format!("[sim.sim.terrain]\nkind = \"{huge}\"\n"), "kind"),
        (format!("{huge} = 1\n"), "xxxx"),
    ] {
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.len() < 4000, "{} bytes: {}…", e.len(), &e[..200]);
        assert!(e.starts_with("train.toml") && e.contains(field), "{e}");
        assert!(e.contains("… (10485760 bytes)"), "{e}");
    }
}
