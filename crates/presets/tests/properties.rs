//! Property tests: a value set by dotted key into a preset, printed as TOML and parsed
//! again, reads back as the value given.

use proptest::prelude::*;

/// Every dotted key of a leaf (a value that is not a table) in `table`.
fn leaf_keys(table: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => leaf_keys(t, &key, out),
            _ => out.push(key),
        }
    }
}

/// The value at dotted `key`.
fn get<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let (path, last) = key.rsplit_once('.').map_or(("", key), |(p, l)| (p, l));
    let mut t = table;
    for part in path.split('.').filter(|p| !p.is_empty()) {
        t = t.get(part)?.as_table()?;
    }
    t.get(last)
}

/// A value as a user writes it after `--set KEY=`, and the TOML value it stands for.
fn value() -> impl Strategy<Value = (String, toml::Value)> {
    prop_oneof![
        any::<i64>().prop_map(|i| (i.to_string(), toml::Value::Integer(i))),
        any::<bool>().prop_map(|b| (b.to_string(), toml::Value::Boolean(b))),
        // Finite floats as Rust prints them (shortest round trip, always with a '.' or 'e').
        any::<f64>()
            .prop_filter("finite", |f| f.is_finite())
            .prop_map(|f| (format!("{f:?}"), toml::Value::Float(f))),
        // Plain words: not TOML, so kept as strings.
        "[a-z][a-z_:]{0,12}"
            .prop_filter("not a TOML keyword", |s| !["true", "false", "inf", "nan"]
                .contains(&s.as_str()))
            .prop_map(|s| (s.clone(), toml::Value::String(s))),
        prop::collection::vec(0i64..200, 0..4).prop_map(|v| {
            let text = format!("{v:?}");
            (
                text,
                toml::Value::Array(v.into_iter().map(toml::Value::Integer).collect()),
            )
        }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn a_value_set_printed_and_parsed_again_reads_back(
        preset in prop::sample::select(presets::names().to_vec()),
        pick in any::<prop::sample::Index>(),
        (text, expected) in value(),
    ) {
        let mut root: toml::Table = presets::text(preset).unwrap().parse().unwrap();
        let mut keys = Vec::new();
        leaf_keys(&root, "", &mut keys);
        let key = pick.get(&keys).clone();
        presets::set_dotted(&mut root, &key, &text).unwrap();
        let printed = toml::to_string(&root).unwrap();
        let parsed: toml::Table = printed.parse().unwrap();
        prop_assert_eq!(parsed, root.clone(), "printing and parsing changed the table");
        let got = get(&root, &key).unwrap();
        prop_assert_eq!(got, &expected, "{} = {}", key, text);
        // The other keys keep their values.
        let fresh: toml::Table = presets::text(preset).unwrap().parse().unwrap();
        for other in keys.iter().filter(|k| **k != key) {
            prop_assert_eq!(get(&root, other), get(&fresh, other), "{}", other);
        }
    }
}
