//! Mirror-descent guided policy search (Montgomery and Levine 2016), the successor the
//! paper proposes, beside the importance-sampled GPS of [`crate::gps`]: it alternates a
//! C-step (each terrain's linear-Gaussian controller improved by LQR on the return's
//! expansion, kept within a KL bound of the policy's linearization) and an S-step (the
//! policy regressed onto those controllers' actions, without importance weights).
//!
//! Built so far, each tested against a closed form or a known system:
//! - [`dynamics`]: time-varying linear-Gaussian dynamics fitted to sampled trajectories
//!   under a prior that pools every time step and sample (normal-inverse-Wishart), so
//!   that a handful of samples per terrain gives a well-posed fit.
//!
//! Not built yet: the policy's linearization by regression, the KL-bounded C-step with
//! its dual, the S-step, the recurrent variant, the wiring into `train`
//! (`gps.algorithm = "mdgps"`) and its grid.

pub mod dynamics;
