//! Cross-check of MLP policy checkpoints against an independent numpy forward pass
//! (`tests/python/forward.py`, reading the file with the PyPI `safetensors` package), and a check
//! that inference does not allocate (this test binary counts allocations per thread).
//! The test installs `safetensors` and `numpy` with pip when they are missing.

use faer::Mat;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::process::Command;
use tt4_shared::mlp::{DEFAULT_HIDDEN, MlpPolicy, MlpScratch};
use tt4_shared::obs::ObservationSpace;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, counting allocations made by the current thread.
struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // try_with: the thread-local may already be gone while a thread shuts down.
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn inference_does_not_allocate() {
    let p = MlpPolicy::new(
        ObservationSpace::parse("acc12").unwrap(),
        &DEFAULT_HIDDEN,
        24,
        0,
    );
    let obs = Mat::from_fn(500, 12, |i, j| (i as f64 * 0.01).sin() + j as f64);
    let mut scratch = MlpScratch::new(&p, 500);
    let mut out = Mat::<f64>::zeros(500, 24);
    let mut action = vec![0.0; 24];
    let single: Vec<f64> = obs.row(0).iter().copied().collect();
    // faer's matmul sizes a per-thread packing buffer on its first calls.
    p.forward(&single, &mut scratch, &mut action);
    p.forward_batch(obs.as_ref(), &mut scratch, out.as_mut());
    let before = allocations();
    for _ in 0..10 {
        p.forward(&single, &mut scratch, &mut action);
    }
    for n in [1, 25, 500] {
        p.forward_batch(
            obs.as_ref().subrows(0, n),
            &mut scratch,
            out.as_mut().subrows_mut(0, n),
        );
    }
    assert_eq!(allocations() - before, 0);
    // The counter works: a batch larger than the scratch grows it.
    let big = Mat::<f64>::zeros(600, 12);
    let mut big_out = Mat::<f64>::zeros(600, 24);
    let before = allocations();
    p.forward_batch(big.as_ref(), &mut scratch, big_out.as_mut());
    assert!(allocations() > before);
}

const PYTHON: &str = "python3";

fn python_has_modules() -> bool {
    let probe = Command::new(PYTHON)
        .args(["-c", "import safetensors, numpy"])
        .output();
    probe.map(|o| o.status.success()).unwrap_or(false)
}

fn ensure_python_modules() {
    if python_has_modules() {
        return;
    }
    let install = Command::new(PYTHON)
        .args(["-m", "pip", "install", "--quiet", "safetensors", "numpy"])
        .output()
        .unwrap_or_else(|e| panic!("cannot run `{PYTHON} -m pip`: {e}"));
    assert!(
        install.status.success() && python_has_modules(),
        "installing safetensors and numpy failed:\n{}",
        String::from_utf8_lossy(&install.stderr)
    );
}

/// A policy with weights large enough that every layer matters, and a non-trivial normalisation.
fn policy() -> MlpPolicy {
    let mut p = MlpPolicy::with_init_std(
        ObservationSpace::parse("rods").unwrap(),
        &[32, 16, 8],
        24,
        0.35,
        21,
    );
    let n = p.network_len();
    p.network_params_mut()[n - 24..]
        .iter_mut()
        .for_each(|b| *b = 0.3);
    let mean: Vec<f64> = (0..18).map(|j| 0.2 * j as f64 - 0.5).collect();
    let std: Vec<f64> = (0..18).map(|j| 0.5 + 0.3 * j as f64).collect();
    p.set_normalisation(&mean, &std);
    let variance: Vec<f64> = (0..24).map(|k| 0.01 * (k + 1) as f64).collect();
    p.set_variance(&variance);
    p.iteration = 4;
    p
}

#[test]
fn python_forward_pass_matches_rust() {
    ensure_python_modules();
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = dir.path().join("policy.safetensors");
    let p = policy();
    p.save(&checkpoint).unwrap();

    let n = 30;
    let obs = Mat::from_fn(n, 18, |i, j| ((i * 5 + j * 11) % 13) as f64 * 0.31 - 1.7);
    let rows: Vec<Vec<f64>> = (0..n)
        .map(|i| obs.row(i).iter().copied().collect())
        .collect();
    let obs_json = dir.path().join("obs.json");
    std::fs::write(&obs_json, serde_json::to_string(&rows).unwrap()).unwrap();

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/forward.py");
    let run = Command::new(PYTHON)
        .arg(&script)
        .arg(&checkpoint)
        .arg(&obs_json)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "forward.py failed:\n{stderr}");
    let reply: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(reply["obs_space"], "rods");
    assert_eq!(reply["iteration"], 4);
    // serde_json's default float parsing can be off by an ulp of f64, never of f32.
    let variance: Vec<f64> = serde_json::from_value(reply["variance"].clone()).unwrap();
    let variance: Vec<f32> = variance.iter().map(|&v| v as f32).collect();
    assert_eq!(variance, p.variance());
    let actions: Vec<Vec<f64>> = serde_json::from_value(reply["actions"].clone()).unwrap();
    assert_eq!(actions.len(), n);

    let mut scratch = MlpScratch::new(&p, n);
    let mut out = vec![0.0; 24];
    let mut batched = Mat::<f64>::zeros(n, 24);
    p.forward_batch(obs.as_ref(), &mut scratch, batched.as_mut());
    let mut spread = 0.0f64;
    for (i, py) in actions.iter().enumerate() {
        p.forward(&rows[i], &mut scratch, &mut out);
        for k in 0..24 {
            let tolerance = 1e-5 * (1.0 + out[k].abs());
            assert!(
                (py[k] - out[k]).abs() < tolerance,
                "obs {i}, action {k}: {} vs {}",
                py[k],
                out[k]
            );
            assert!(
                (py[k] - batched[(i, k)]).abs() < tolerance,
                "batched, obs {i}, action {k}"
            );
            spread = spread.max((out[k] - actions[0][k]).abs());
        }
    }
    // The comparison only means something if the outputs depend on the observation.
    assert!(spread > 0.1, "outputs barely vary ({spread})");
}
