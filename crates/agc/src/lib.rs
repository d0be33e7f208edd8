//! agc (under construction).
