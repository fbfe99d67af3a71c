use super::*;
use faer::Mat;

/// The test policy's input: six values (the `acc6` space).
fn space() -> ObservationSpace {
    ObservationSpace::acc6()
}

/// Straightforward f64 re-implementation of the forward pass from the flat layout alone.
fn reference_forward(p: &MlpPolicy, obs: &[f64]) -> Vec<f64> {
    let flat = p.flat_params();
    let mut h: Vec<f64> = obs
        .iter()
        .zip(p.obs_mean().iter().zip(p.obs_std()))
        .map(|(&o, (&m, &s))| ((o - m as f64) / s as f64) as f32 as f64)
        .collect();
    let mut offset = 0;
    let n_layers = p.hidden().len() + 1;
    for l in 0..n_layers {
        let inputs = h.len();
        let outputs = if l + 1 == n_layers {
            p.action_dim()
        } else {
            p.hidden()[l]
        };
        let w = &flat[offset..offset + inputs * outputs];
        let b = &flat[offset + inputs * outputs..offset + (inputs + 1) * outputs];
        offset += (inputs + 1) * outputs;
        h = (0..outputs)
            .map(|r| {
                let z: f64 = (0..inputs)
                    .map(|c| w[r * inputs + c] as f64 * h[c])
                    .sum::<f64>()
                    + b[r] as f64;
                if l + 1 == n_layers { z } else { z.max(0.0) }
            })
            .collect();
    }
    h
}

fn test_policy() -> MlpPolicy {
    let mut p = MlpPolicy::with_init_std(space(), &[16, 9], 4, 0.4, 7);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let normal = Normal::new(0.0f32, 0.3).unwrap();
    p.network_params_mut()
        .iter_mut()
        .for_each(|x| *x += normal.sample(&mut rng));
    p.set_normalisation(
        &[0.1, -0.2, 0.3, 1.5, -2.0, 0.7],
        &[1.0, 2.0, 0.5, 1e-6, 3.0, 0.8],
    );
    p.set_variance(&[0.1, 0.2, 0.3, 0.4]);
    p.iteration = 12;
    p
}

fn observations(n: usize, dim: usize) -> Mat<f64> {
    Mat::from_fn(n, dim, |i, j| {
        ((i * 7 + j * 3) % 11) as f64 * 0.37 - 1.8 + 0.01 * j as f64
    })
}

#[test]
fn forward_matches_reference_and_batch_matches_single() {
    let p = test_policy();
    let obs = observations(40, 6);
    let mut scratch = MlpScratch::new(&p, 1);
    let mut out = vec![0.0; 4];
    let mut batched = Mat::<f64>::zeros(40, 4);
    // Starting with a 1-column scratch also checks that the batched call grows it.
    p.forward_batch(obs.as_ref(), &mut scratch, batched.as_mut());
    for i in 0..40 {
        let o: Vec<f64> = (0..6).map(|j| obs[(i, j)]).collect();
        p.forward(&o, &mut scratch, &mut out);
        let reference = reference_forward(&p, &o);
        for k in 0..4 {
            assert!((out[k] - reference[k]).abs() < 1e-4 * (1.0 + reference[k].abs()));
            assert!((batched[(i, k)] - out[k]).abs() < 1e-5 * (1.0 + out[k].abs()));
        }
    }
}

#[test]
fn flat_layout_is_as_documented() {
    let p = test_policy();
    let flat = p.flat_params();
    assert_eq!(
        p.flat_len(),
        (6 * 16 + 16) + (16 * 9 + 9) + (9 * 4 + 4) + 6 + 6 + 4
    );
    // W_1 row 2, column 3 sits after layer 0 at row-major position 2·16 + 3.
    assert_eq!(p.weight(1)[(2, 3)], flat[(6 * 16 + 16) + 2 * 16 + 3]);
    assert_eq!(p.bias(2)[1], flat[(6 * 16 + 16) + (16 * 9 + 9) + 9 * 4 + 1]);
    let n = p.network_len();
    assert_eq!(&flat[n..n + 6], p.obs_mean());
    assert_eq!(
        flat[n + 6 + 3],
        MIN_OBS_STD as f32,
        "std is clamped to MIN_OBS_STD"
    );
    assert_eq!(&flat[n + 12..], &[0.1f32, 0.2, 0.3, 0.4]);

    let mut q = MlpPolicy::new(space(), &[16, 9], 4, 99);
    assert_ne!(q.flat_params(), flat);
    q.load_flat(flat).unwrap();
    assert_eq!(q.flat_params(), flat);
    let err = q.load_flat(&flat[1..]).unwrap_err();
    assert_eq!(
        err,
        FlatLengthError {
            expected: flat.len(),
            found: flat.len() - 1
        }
    );
}

#[test]
fn new_policy_follows_gps_initialisation() {
    let p = MlpPolicy::new(space(), &DEFAULT_HIDDEN, 24, 1);
    assert!(!p.normalisation_fitted());
    assert!(p.variance().iter().all(|&v| v == DEFAULT_INIT_VARIANCE));
    assert!(p.obs_std().iter().all(|&s| s == 1.0) && p.obs_mean().iter().all(|&m| m == 0.0));
    let w = &p.network_params()[..p.layers()[1].weight_offset];
    let (weights, biases) = w.split_at(6 * 128);
    let rms = (weights.iter().map(|x| x * x).sum::<f32>() / weights.len() as f32).sqrt();
    assert!(
        (rms - DEFAULT_INIT_WEIGHT_STD).abs() < 0.1 * DEFAULT_INIT_WEIGHT_STD,
        "rms {rms}"
    );
    assert!(biases.iter().all(|&b| b == 0.0));
    assert_eq!(p, MlpPolicy::new(space(), &DEFAULT_HIDDEN, 24, 1), "seeded");
}

#[test]
fn save_load_round_trips_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    let p = test_policy();
    p.save(&path).unwrap();
    // A second save replaces the file and leaves no temporary behind.
    p.save(&path).unwrap();
    let entries: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(entries.len(), 1);
    let expectation = CheckpointExpectation {
        obs_space: space(),
        action_dim: 4,
    };
    let q = MlpPolicy::load(&path, &expectation).unwrap();
    let bits = |p: &MlpPolicy| {
        p.flat_params()
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&p), bits(&q));
    assert_eq!(p, q);
    assert!(q.normalisation_fitted());
    assert_eq!(q.iteration, 12);
}

#[test]
fn the_same_policy_is_the_same_file_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (
        dir.path().join("a.safetensors"),
        dir.path().join("b.safetensors"),
    );
    let p = test_policy();
    p.save(&a).unwrap();
    p.save(&b).unwrap();
    let bytes = std::fs::read(&a).unwrap();
    assert_eq!(bytes, std::fs::read(&b).unwrap());
    // The metadata keys are written in order, whatever order a HashMap visits them in.
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let keys: Vec<&String> = header.metadata().as_ref().unwrap().keys().collect();
    assert!(keys.len() > 5);
    let text = String::from_utf8_lossy(&bytes);
    let positions: Vec<usize> = {
        let mut k = keys.clone();
        k.sort();
        k.iter()
            .map(|k| text.find(&format!("\"{k}\":")).unwrap())
            .collect()
    };
    assert!(positions.windows(2).all(|w| w[0] < w[1]), "{positions:?}");
}

#[test]
fn load_reports_what_differs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    test_policy().save(&path).unwrap();
    let good = CheckpointExpectation {
        obs_space: space(),
        action_dim: 4,
    };
    let cases = [
        (
            CheckpointExpectation {
                obs_space: ObservationSpace::parse("acc12").unwrap(),
                ..good.clone()
            },
            "obs_space",
            "acc12",
        ),
        (
            CheckpointExpectation {
                action_dim: 24,
                ..good.clone()
            },
            "action_dim",
            "24",
        ),
    ];
    for (expectation, field, wanted) in cases {
        let message = MlpPolicy::load(&path, &expectation)
            .unwrap_err()
            .to_string();
        assert!(message.contains("policy.safetensors"), "{message}");
        assert!(message.contains(&format!("`{field}`")), "{message}");
        assert!(message.contains(wanted), "{message}");
        let found = match field {
            "obs_space" => "acc6",
            _ => "4",
        };
        assert!(message.contains(&format!("`{found}`")), "{message}");
    }
    let missing = dir.path().join("absent.safetensors");
    let message = MlpPolicy::load(&missing, &good).unwrap_err().to_string();
    assert!(message.contains("absent.safetensors"), "{message}");
    std::fs::write(&path, b"not a checkpoint").unwrap();
    let err = MlpPolicy::load(&path, &good).unwrap_err();
    assert!(matches!(err, CheckpointError::Format { .. }), "{err}");
}

#[test]
fn load_rejects_non_finite_values_naming_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    let expectation = CheckpointExpectation {
        obs_space: space(),
        action_dim: 4,
    };
    // A NaN weight of the second layer (flat index 5 of layers.1.weight), an infinite obs_std.
    let mut p = test_policy();
    let second_layer = 6 * 16 + 16;
    p.network_params_mut()[second_layer + 5] = f32::NAN;
    p.save(&path).unwrap();
    let e = MlpPolicy::load(&path, &expectation)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("policy.safetensors") && e.contains("`layers.1.weight`") && e.contains("NaN"),
        "{e}"
    );
    let mut p = test_policy();
    p.set_normalisation(&[0.0; 6], &[1.0, 1.0, f64::INFINITY, 1.0, 1.0, 1.0]);
    p.save(&path).unwrap();
    let e = MlpPolicy::load(&path, &expectation)
        .unwrap_err()
        .to_string();
    assert!(e.contains("`obs_std`") && e.contains("inf"), "{e}");
}
