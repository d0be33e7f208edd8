//! relations (under construction).
