//! The `clothwm` command line.
fn main() {}
