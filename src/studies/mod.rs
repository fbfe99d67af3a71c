//! The studies behind docs/RESULTS.md, each run by one `study` subcommand whose flags
//! ([`crate::cli::study`]) become its settings:
//!
//! - [`comparison`]: the paper's comparisons, observation spaces (Figs. 5–7) and PIGPS against
//!   MDGPS on rough ground (Fig. 9), trained in process over seeds;
//! - [`robustness`]: one trained policy on robots that are not its model (latency, motor spread,
//!   asymmetry, masses, friction), drawn per cell;
//! - [`seeds`]: one training configuration over seeds, each policy through [`robustness`].
//!
//! Each writes its JSON, Markdown and plots atomically after every variant, cell or seed, so an
//! interrupted study resumes where it stopped.

pub mod comparison;
pub mod robustness;
pub mod seeds;
