//! Durations as the plan and the report write them: `42 s`, `12.5 min`, `3.2 h`, `4.2 days`.

/// Seconds as `42 s`, `12.5 min`, `3.2 h` or `4.2 days`.
pub fn fmt_duration(s: f64) -> String {
    let (div, unit, dec) = duration_unit(s);
    format!("{:.*} {unit}", dec, s / div)
}

/// The unit a duration of `s` seconds reads best in: (seconds per unit, name, decimals).
pub fn duration_unit(s: f64) -> (f64, &'static str, usize) {
    match s.abs() {
        a if a >= 172_800.0 => (86_400.0, "days", 1),
        a if a >= 7200.0 => (3600.0, "h", 1),
        a if a >= 120.0 => (60.0, "min", 1),
        _ => (1.0, "s", 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_in_the_largest_unit_that_keeps_two_figures() {
        assert_eq!(fmt_duration(42.0), "42 s");
        assert_eq!(fmt_duration(119.0), "119 s");
        assert_eq!(fmt_duration(750.0), "12.5 min");
        assert_eq!(fmt_duration(11_520.0), "3.2 h");
        assert_eq!(fmt_duration(360_000.0), "4.2 days");
        assert_eq!(fmt_duration(-750.0), "-12.5 min");
    }
}
