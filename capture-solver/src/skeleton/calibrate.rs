//! Subject calibration.
