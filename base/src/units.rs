//! Physical constants used across the world model (SI units).

/// Speed of light in vacuum, m/s. Air (n ≈ 1.0003) is treated as vacuum: the 0.03 %
/// difference is far below the calibrated depth offset d_o (paper eq. 21).
pub const SPEED_OF_LIGHT: f64 = 299_792_458.0;

/// Planck constant, J s.
pub const PLANCK: f64 = 6.626_070_15e-34;

/// Seconds per picosecond.
pub const PS: f64 = 1e-12;

/// Seconds per nanosecond.
pub const NS: f64 = 1e-9;
