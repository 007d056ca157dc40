//! Memory-based kernel densities with diagonal Gaussian kernels and their conditionals
//! (Kopicki et al., eqs. 8-14).
//!
//! A [`KernelDensity`] stores its N x D joint samples column by column (struct of arrays), so the
//! scans that dominate the cost (distances over a subset of dimensions) run over contiguous memory,
//! and [`KernelDensity::add`] appends without rebuilding anything. Kernel `j` is a Gaussian whose
//! standard deviation is the bandwidth `h_j`.
//!
//! Every density is computed in log space with log-sum-exp: a product of 18 kernels underflows f64
//! long before it stops mattering.
//!
//! Note on eq. 10 of the paper: it writes the kernel as `exp(-(x)^2 / h^2) / (sqrt(2 pi) h)`, which
//! is not normalised. We use the real Gaussian `exp(-x^2 / (2 h^2)) / (sqrt(2 pi) h)`, consistent
//! with eqs. 8, 13 and 14.

//! One idea per module:
//!
//! - [`density`]: [`KernelDensity`], the N x D joint samples by column, the bandwidth rule, the
//!   joint density;
//! - [`conditional`]: the conditional `p(z | y)`: which samples it keeps (a full scan, a cap of
//!   the closest, a fallback to the nearest, or the k-d [`CondIndex`]) and the weighted
//!   [`Conditional`] they make (density, sampling, mean);
//! - [`local_linear`]: the conditional's samples moved along its local linear trend to the query
//!   ([`Conditional::shift_local_linear`]);
//! - [`scan`]: the hot loops of the selection (blockwise distances with an early exit, the index's
//!   leaf bounds) and their AVX2 / AVX-512 paths;
//! - `index`: the k-d index over the conditioning columns;
//! - [`math`]: log-sum-exp and the random draws;
//! - [`exp`], at the bottom: the libm-free `exp` (f64 and f32) and its fixed-lane sums;
//! - `error`: [`KdeError`], [`BandwidthRule`], [`Fallback`] and the input checks.

pub mod conditional;
pub mod density;
mod error;
pub mod exp;
mod index;
pub mod local_linear;
pub mod math;
pub mod scan;
#[cfg(test)]
mod tests;

pub use conditional::Conditional;
pub use density::KernelDensity;
pub use error::{BandwidthRule, Fallback, KdeError};
pub use exp::{exp_nonpositive, exp_nonpositive_f32, lanes_exp_sum, sum_exp_below, LANES};
pub use index::{CondIndex, LEAF as INDEX_LEAF, MIN_INDEXED};
pub use local_linear::LocalLinear;
pub use math::{logsumexp, standard_normal, uniform01};

/// Smallest bandwidth a rule of thumb may produce. Constant columns (planar motion: z, roll,
/// pitch all zero) have zero variance and would give h = 0 and an infinite density; a micrometre
/// / microradian is below any resolution the pushing data has, so it keeps such a column sharp
/// without dividing by zero. User-supplied bandwidths must be positive but are not floored.
pub const MIN_BANDWIDTH: f64 = 1e-6;

/// Default maximum squared Mahalanobis distance for the conditional (eq. 11). A sample at
/// `d = 50` has weight `exp(-25) ~ 1e-11` relative to an exact match, so samples beyond it are
/// negligible whenever a close sample exists.
pub const DEFAULT_D_MAX: f64 = 50.0;

/// Default number of samples the `Nearest` fallback keeps: enough for a smooth density over the
/// six motion dimensions (a handful per dimension), few enough to stay local. The NumPy
/// reference uses the same value.
pub const DEFAULT_K_NEAREST: usize = 32;

pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;
