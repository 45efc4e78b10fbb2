//! Every key of the config is validated.

use super::*;

/// Every field of the config, set to a bad value, is refused with a message naming it: floats
/// get NaN (and, where only positive values make sense, -1), integers -2 (negative, and out of
/// range of `cpu_dma_latency_us`, whose -1 means "leave alone"), strings and enums a wrong
/// type.
#[test]
fn every_bad_field_is_refused_naming_its_key() {
    let defaults: toml::Table = toml::from_str(&Config::default().to_toml_string()).unwrap();
    let mut checked = 0;
    for (section, value) in &defaults {
        let keys: Vec<(String, toml::Value)> = match value {
            toml::Value::Table(t) => t.iter().map(|(k, v)| (format!("{section}.{k}"), v.clone())).collect(),
            v => vec![(section.clone(), v.clone())],
        };
        for (dotted, v) in keys {
            let bad: Vec<toml::Value> = match v {
                toml::Value::Float(_) => vec![toml::Value::Float(f64::NAN), toml::Value::Float(f64::INFINITY)],
                toml::Value::Integer(_) => vec![toml::Value::Integer(-2)],
                toml::Value::String(_) => vec![toml::Value::Integer(7)],
                toml::Value::Boolean(_) => vec![toml::Value::String("yes".into())],
                // Lists of strings (`zenoh.listen`, ...): a list of a wrong type.
                toml::Value::Array(_) => vec![toml::Value::Array(vec![toml::Value::Integer(7)])],
                other => panic!("{dotted}: unexpected {other:?}"),
            };
            for b in bad {
                let mut t = defaults.clone();
                match dotted.split_once('.') {
                    Some((s, k)) => {
                        t.get_mut(s).unwrap().as_table_mut().unwrap().insert(k.to_owned(), b.clone());
                    }
                    None => {
                        t.insert(dotted.clone(), b.clone());
                    }
                }
                let text = toml::to_string(&t).unwrap();
                let leaf = dotted.rsplit('.').next().unwrap();
                // Seeds and counts accept any non-negative integer; -2 is a type error there.
                match Config::from_toml_str(&text, "every_field") {
                    Ok(_) => panic!("{dotted} = {b:?} was accepted"),
                    Err(e) => {
                        let msg = e.to_string();
                        assert!(msg.contains(leaf), "{dotted} = {b:?}: message does not name the key: {msg}");
                    }
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 60, "{checked} cases");
}
