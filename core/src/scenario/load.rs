//! Reading a scenario: TOML text to [`Scenario`], the file or the built-in default, and the
//! `--set key=value` overrides. Validation is `validate.rs`.

use super::{Scenario, ScenarioError};
use std::path::Path;

impl Scenario {
    /// Parses a scenario from TOML text (not yet validated).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let parse =
            |e: toml::de::Error| ScenarioError::Parse { origin: origin.to_string(), message: e.to_string() };
        let table: toml::Table = toml::from_str(text).map_err(parse)?;
        sections_are_tables(&table)
            .map_err(|message| ScenarioError::Parse { origin: origin.to_string(), message })?;
        toml::Value::Table(table).try_into().map_err(parse)
    }

    /// Loads `path` (or the built-in default when `None`), applies `key=value` overrides in
    /// order, and validates the result.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Scenario, ScenarioError> {
        let mut s = match path {
            None => Scenario::default(),
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|source| ScenarioError::Io { path: p.display().to_string(), source })?;
                Scenario::from_toml_str(&text, &p.display().to_string())?
            }
        };
        s.apply_overrides(overrides)?;
        s.validate()?;
        Ok(s)
    }

    /// Applies `key=value` overrides: `guidance.k_cone=2`, `agents.2.speed_mps=12`
    /// (agents 1-based), `sensing.mode=lidar`. The value is read as a TOML value, or as a
    /// string when it is not one. Unknown keys are errors.
    pub fn apply_overrides(&mut self, overrides: &[String]) -> Result<(), ScenarioError> {
        if overrides.is_empty() {
            return Ok(());
        }
        let mut root = toml::Value::try_from(&*self).map_err(|e| ScenarioError::Override {
            key: String::new(),
            reason: format!("cannot serialise the scenario: {e}"),
        })?;
        for item in overrides {
            let (key, raw) = item.split_once('=').ok_or_else(|| ScenarioError::Override {
                key: item.clone(),
                reason: "expected key=value".into(),
            })?;
            let (key, raw) = (key.trim(), raw.trim());
            let value = parse_override_value(raw);
            let slot = lookup_mut(&mut root, key)
                .map_err(|reason| ScenarioError::Override { key: key.to_string(), reason })?;
            *slot = value;
        }
        if let toml::Value::Table(t) = &root {
            sections_are_tables(t)
                .map_err(|reason| ScenarioError::Override { key: overrides.join(" "), reason })?;
        }
        *self = root.try_into().map_err(|e: toml::de::Error| ScenarioError::Override {
            key: overrides.join(" "),
            reason: e.to_string(),
        })?;
        Ok(())
    }
}

/// Every section is a table and `agents` a list of tables: serde would also read a struct
/// from a list, by position (`limits = [1.0, 2.0]` would set the first two limits).
fn sections_are_tables(root: &toml::Table) -> Result<(), String> {
    const LISTS: [(&str, &str); 2] = [("agents", "[[agents]]"), ("obstacles", "[[obstacles]]")];
    for (key, v) in root {
        let list = LISTS.iter().find(|(k, _)| k == key).map(|(_, header)| *header);
        let ok = match (list, v) {
            (Some(header), toml::Value::Array(a)) => {
                if let Some(i) = a.iter().position(|x| !x.is_table()) {
                    return Err(format!(
                        "`{key}.{}` must be a table ({header}), got {}",
                        i + 1,
                        a[i].type_str()
                    ));
                }
                true
            }
            (Some(_), _) => false,
            (None, x) => x.is_table(),
        };
        if !ok {
            return Err(format!(
                "`{key}` must be a {}, got {}",
                list.map_or("table".to_string(), |h| format!("list of tables ({h})")),
                v.type_str()
            ));
        }
    }
    Ok(())
}

fn parse_override_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// Finds the value at a dotted key; array indices are 1-based (`agents.2.speed_mps`).
fn lookup_mut<'a>(root: &'a mut toml::Value, key: &str) -> Result<&'a mut toml::Value, String> {
    let mut cur = root;
    let mut walked = String::new();
    for part in key.split('.') {
        cur = match cur {
            toml::Value::Table(t) => t.get_mut(part).ok_or_else(|| {
                format!(
                    "unknown key `{part}` in `{}`",
                    if walked.is_empty() { "the scenario" } else { &walked }
                )
            })?,
            toml::Value::Array(a) => {
                let len = a.len();
                let idx: usize = part
                    .parse()
                    .map_err(|_| format!("`{part}` is not an index (1-based) into `{walked}`"))?;
                if idx == 0 || idx > len {
                    return Err(format!("index {idx} out of range: `{walked}` has {len} entries (1-based)"));
                }
                &mut a[idx - 1]
            }
            _ => return Err(format!("`{walked}` is not a table")),
        };
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(part);
    }
    Ok(cur)
}
