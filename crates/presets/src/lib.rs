//! The presets shipped with clothwm, as TOML text, and the one way a configuration is
//! loaded: a [`Source`] (a preset, a file or the defaults) read into a TOML table whose
//! sections are checked, deserialised into the caller's type ([`from_table`]), then
//! dotted-key overrides applied to it ([`set`]).
//!
//! Kept apart from the study's `Config` so that a program that only needs the environment
//! (the Python package) loads a preset's or a file's `[env]` section the way the CLI loads
//! the whole configuration, without building the models.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// The presets shipped with clothwm: name, what it is for, TOML text.
pub const PRESETS: [(&str, &str, &str); 6] = [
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
    (
        "decide",
        "at most about 2 h: quick's study, seeds added until findings 1 and 2 are decided (or 20)",
        include_str!("../../../configs/decide.toml"),
    ),
    (
        "decide-pixels",
        "about 40 min: the picker-colour contest for V, as a sweep of env.render.picker_rgb",
        include_str!("../../../configs/decide-pixels.toml"),
    ),
];

/// The top-level sections of a clothwm config file (the study's `Config` checks that it has
/// exactly these): a program that reads only some of them can still refuse a misspelt one.
pub const SECTIONS: [&str; 11] = [
    "env", "policy", "study", "vae", "mdrnn", "cnn", "cmaes", "dream", "plan", "report", "dynamics",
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
pub fn names() -> [&'static str; 6] {
    PRESETS.map(|(n, _, _)| n)
}

/// Errors loading a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key, a value of the wrong type or out of range.
    #[error("invalid config {origin}: {message}")]
    Parse {
        /// The file or preset it came from.
        origin: String,
        /// The parser's or the check's message, naming the key (and line).
        message: String,
    },
    /// No preset has this name.
    #[error("unknown preset `{name}`; available presets: {available}")]
    UnknownPreset {
        /// The name asked for.
        name: String,
        /// The names that exist.
        available: String,
    },
    /// Both a preset and a file were given.
    #[error("give a preset or a config file, not both")]
    PresetAndFile,
}

/// Where a configuration comes from.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Source {
    /// Every key at its documented default.
    #[default]
    Defaults,
    /// A preset shipped with clothwm, by name.
    Preset(String),
    /// A TOML file; keys it does not give take their defaults.
    File(PathBuf),
}

impl Source {
    /// The source a program's two optional arguments name (at most one of them); `default`
    /// when they name none.
    pub fn of(
        preset: Option<&str>,
        file: Option<&Path>,
        default: Source,
    ) -> Result<Self, ConfigError> {
        match (preset, file) {
            (Some(_), Some(_)) => Err(ConfigError::PresetAndFile),
            (Some(name), None) => Ok(Self::Preset(name.to_string())),
            (None, Some(path)) => Ok(Self::File(path.to_path_buf())),
            (None, None) => Ok(default),
        }
    }

    /// The name a run records it by: the preset's name, the file's path, or `defaults`.
    pub fn name(&self) -> String {
        match self {
            Self::Defaults => "defaults".to_string(),
            Self::Preset(name) => name.clone(),
            Self::File(path) => path.display().to_string(),
        }
    }

    /// How errors name it: ``preset `quick` ``, the file's path, or `the defaults`.
    pub fn origin(&self) -> String {
        match self {
            Self::Defaults => "the defaults".to_string(),
            Self::Preset(name) => format!("preset `{name}`"),
            Self::File(path) => path.display().to_string(),
        }
    }

    /// Its TOML table, with its sections checked ([`parse`]).
    pub fn table(&self) -> Result<toml::Table, ConfigError> {
        match self {
            Self::Defaults => Ok(toml::Table::new()),
            Self::Preset(name) => {
                let text = text(name).map_err(|_| ConfigError::UnknownPreset {
                    name: name.clone(),
                    available: names().join(", "),
                })?;
                parse(text, &self.origin())
            }
            Self::File(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
                    path: path.clone(),
                    source,
                })?;
                parse(&text, &self.origin())
            }
        }
    }
}

/// Parses a clothwm config document into its table; an unknown top-level section is an
/// error that lists the known ones. `origin` names the document in errors.
pub fn parse(text: &str, origin: &str) -> Result<toml::Table, ConfigError> {
    let bad = |message: String| ConfigError::Parse {
        origin: origin.to_string(),
        message,
    };
    let root: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| bad(e.to_string().trim_end().to_string()))?;
    if let Some(unknown) = root.keys().find(|k| !SECTIONS.contains(&k.as_str())) {
        return Err(bad(format!(
            "unknown section `{unknown}`; a clothwm config has {}",
            SECTIONS.join(", ")
        )));
    }
    Ok(root)
}

/// `table` as a `T` (unknown keys and ill-typed values are the type's own errors, which
/// name the key); `origin` names the document in errors.
pub fn from_table<T: DeserializeOwned>(table: toml::Table, origin: &str) -> Result<T, ConfigError> {
    table
        .try_into()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
}

/// `value` with the dotted `key` set to `raw` ([`set_dotted`]), through its whole table
/// (every default filled in, so every section on the way exists); the message names the
/// part of the key or the value that is wrong. `value` itself is left as it was.
pub fn set<T: Serialize + DeserializeOwned>(value: &T, key: &str, raw: &str) -> Result<T, String> {
    let mut root = toml::Table::try_from(value).map_err(|e| e.to_string())?;
    set_dotted(&mut root, key, raw)?;
    root.try_into()
        .map_err(|e: toml::de::Error| e.to_string().trim_end().to_string())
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

    #[derive(Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Solver {
        substeps: u32,
    }

    #[derive(Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Env {
        horizon: u32,
        solver: Solver,
    }

    #[derive(Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Doc {
        env: Env,
    }

    #[test]
    fn a_source_is_a_preset_a_file_or_the_default_never_two() {
        let file = Path::new("my.toml");
        let of = |p, f| Source::of(p, f, Source::Preset("quick".into()));
        assert_eq!(of(None, None).unwrap(), Source::Preset("quick".into()));
        assert_eq!(of(Some("smoke"), None).unwrap().name(), "smoke");
        assert_eq!(of(None, Some(file)).unwrap().name(), "my.toml");
        assert!(matches!(
            of(Some("smoke"), Some(file)),
            Err(ConfigError::PresetAndFile)
        ));
        assert!(Source::Defaults.table().unwrap().is_empty());
        let err = Source::Preset("fast".into())
            .table()
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`fast`") && err.contains("smoke, quick"),
            "{err}"
        );
        let err = Source::File("/no/such/clothwm.toml".into())
            .table()
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cannot read config file /no/such/clothwm.toml"),
            "{err}"
        );
    }

    #[test]
    fn a_document_with_an_unknown_section_is_refused_naming_it() {
        assert!(parse("[env]\nhorizon = 5\n[cmaes]\npopsize = 4\n", "t").is_ok());
        let err = parse("[evn]\nhorizon = 5\n", "file.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("file.toml") && err.contains("unknown section `evn`"),
            "{err}"
        );
        let err = parse("[env\n", "file.toml").unwrap_err().to_string();
        assert!(err.contains("invalid config file.toml"), "{err}");
    }

    #[test]
    fn set_reaches_a_section_the_document_left_out_and_names_a_bad_key() {
        let doc: Doc = from_table(parse("[env]\nhorizon = 7\n", "t").unwrap(), "t").unwrap();
        assert_eq!(doc.env.horizon, 7);
        let changed = set(&doc, "env.solver.substeps", "12").unwrap();
        assert_eq!(changed.env.solver.substeps, 12);
        assert_eq!(changed.env.horizon, 7);
        assert_eq!(doc.env.solver.substeps, 0, "the original is left as it was");
        let err = set(&doc, "env.solver.substepz", "3").unwrap_err();
        assert!(err.contains("substepz"), "{err}");
        let err = set(&doc, "env.horizon", "\"long\"").unwrap_err();
        assert!(err.contains("horizon"), "{err}");
        let err = from_table::<Doc>(parse("[env]\nhorizn = 7\n", "t").unwrap(), "doc")
            .unwrap_err()
            .to_string();
        assert!(err.contains("doc") && err.contains("horizn"), "{err}");
    }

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
