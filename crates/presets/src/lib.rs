//! The presets shipped with clothwm, as TOML text, and dotted-key overrides of a TOML table.
//!
//! Kept apart from the study's `Config` so that a program that only needs the environment
//! (the Python package) can read a preset's `[env]` section without the models.

/// The presets shipped with clothwm: name, what it is for, TOML text.
pub const PRESETS: [(&str, &str, &str); 4] = [
    (
        "smoke",
        "seconds: a tiny cloth and run, for tests",
        include_str!("../../../configs/smoke.toml"),
    ),
    (
        "quick",
        "minutes on a laptop: coarse cloth, few rollouts and generations",
        include_str!("../../../configs/quick.toml"),
    ),
    (
        "paper",
        "the study's numbers at SoftGym's resolution, one fixed start state",
        include_str!("../../../configs/paper.toml"),
    ),
    (
        "paper-variations",
        "paper, each episode on one of SoftGym's 1 000 cached cloth variations",
        include_str!("../../../configs/paper-variations.toml"),
    ),
];

/// The top-level sections of a clothwm config file (the study's `Config` checks that it has
/// exactly these): a program that reads only some of them can still refuse a misspelt one.
pub const SECTIONS: [&str; 10] = [
    "env", "policy", "study", "vae", "mdrnn", "cnn", "cmaes", "dream", "plan", "report",
];

/// The TOML text of the preset `name`, or an error that lists the presets there are.
pub fn text(name: &str) -> Result<&'static str, String> {
    match PRESETS.iter().find(|(n, _, _)| *n == name) {
        Some((_, _, text)) => Ok(text),
        None => Err(format!(
            "unknown preset `{name}`; available presets: {}",
            names().join(", ")
        )),
    }
}

/// The presets' names.
pub fn names() -> [&'static str; 4] {
    PRESETS.map(|(n, _, _)| n)
}

/// Sets `key` (dotted, e.g. `cmaes.popsize`) in `root` to `value`, read as a TOML value (a
/// number, `true`, `[96, 58]`, a quoted string) or as a plain string when it is not one.
/// Every section on the way must exist already; the last part may be new (the caller's
/// deserialisation decides whether it is a known key). The error says which part is wrong.
pub fn set_dotted(root: &mut toml::Table, key: &str, value: &str) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.trim().is_empty()) {
        return Err(format!("`{key}` is not a dotted key like cmaes.popsize"));
    }
    let (last, path) = parts.split_last().expect("split yields one part at least");
    let mut table = root;
    for (i, part) in path.iter().enumerate() {
        table = match table.get_mut(*part) {
            Some(toml::Value::Table(t)) => t,
            _ => return Err(format!("unknown section `{}`", parts[..=i].join("."))),
        };
    }
    table.insert(last.to_string(), parse_value(value));
    Ok(())
}

/// `value` as a TOML value, or as a string when it does not parse as one.
pub fn parse_value(value: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_is_a_toml_table_and_unknown_names_list_the_known() {
        for name in names() {
            let text = text(name).unwrap();
            assert!(text.parse::<toml::Table>().is_ok(), "preset {name} parses");
        }
        let err = text("fast").unwrap_err();
        assert!(
            err.contains("`fast`") && err.contains("smoke, quick, paper"),
            "{err}"
        );
    }

    #[test]
    fn set_dotted_reads_toml_values_and_names_a_missing_section() {
        let mut root: toml::Table = "[a.b]\nc = 1\n".parse().unwrap();
        set_dotted(&mut root, "a.b.c", "2").unwrap();
        set_dotted(&mut root, "a.b.grid", "[96, 58]").unwrap();
        set_dotted(&mut root, "a.name", "wgpu:1").unwrap();
        let b = root["a"]["b"].as_table().unwrap();
        assert_eq!(b["c"].as_integer(), Some(2));
        assert_eq!(b["grid"].as_array().unwrap().len(), 2);
        assert_eq!(root["a"]["name"].as_str(), Some("wgpu:1"));
        let err = set_dotted(&mut root, "a.x.c", "1").unwrap_err();
        assert!(err.contains("`a.x`"), "{err}");
        let err = set_dotted(&mut root, "a..c", "1").unwrap_err();
        assert!(err.contains("dotted key"), "{err}");
    }
}
