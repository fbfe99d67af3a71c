//! The learner: guided policy search numerics and the learner process.
//!
//! Module map:
//! - [`gmm`]: Gaussian mixture model (EM) and its normal-inverse-Wishart prior.
//! - [`dynamics`]: linear-Gaussian dynamics fits with a GMM prior (Algorithm 1, line 3).
//! - [`policy_fit`]: linearisation of the global policy around the samples (line 4).
//! - [`cost_expansion`]: quadratic expansion of the per-step cost, averaged over samples.
//! - [`lqg`]: LQG backward pass on the KL-augmented cost and forward pass for the marginals.
//! - [`kl`]: KL divergence between two linear-Gaussian trajectory distributions.
//! - [`c_step`]: the KL-constrained C-step (η dual search) and the ε step-multiplier rule.
//! - [`pi2`]: PI² update of a linear-Gaussian controller (PIGPS C-step).
//! - [`sstep`]: the S-step: supervised, precision-weighted training of the global MLP policy.
//! - [`lqr`]: the LQR baseline controller for the TT-4 (linearised about the rest pose on each base).
//! - [`samples`]: a condition's samples of an iteration, copied once into contiguous arrays.
//! - [`mdgps`]: one MDGPS / PIGPS iteration, top to bottom, as in the paper's Algorithm 1.
//! - [`checkpoint`]: the learner's whole training state on disk (atomic writes).
//! - [`metrics`]: `metrics.jsonl`, one typed line per iteration, crash-safe across resumes.
//! - [`process`]: the learner process (collect over iceoryx2, iterate, checkpoint, metrics).
//! - [`roster`]: the workers each round is dealt to, joined hosts included, and who left.
//! - [`validation`]: each iterate's validation runs (made by the workers while the learner
//!   computes), and the choice of the iterate handed over.
//! - [`inprocess`]: training in one process on [`tt4_shared::sampling`] (tests, tuning, studies).
//! - [`bench`](mod@bench): benchmarks of the numerics, reported by `tt4-cluster bench learner`.
pub mod bench;
pub mod c_step;
pub mod checkpoint;
pub mod cost_expansion;
pub mod dynamics;
pub mod gmm;
pub mod inprocess;
pub mod kl;
pub mod lqg;
pub mod lqr;
pub mod mdgps;
pub mod metrics;
pub mod pi2;
pub mod policy_fit;
pub mod process;
pub mod roster;
pub mod samples;
pub mod sstep;
pub mod validation;
