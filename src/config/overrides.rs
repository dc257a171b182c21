//! `--set key.path=value` overrides and the deserialization of the config text.

use std::path::Path;

use super::raw::RawConfig;
use super::LoadError;

/// Parses config text, applies the overrides in order, and deserializes the result.
///
/// An override's value is parsed as a TOML value (`tdc.offset_deg=0.4`,
/// `engine.firing_order=[1,3,4,2]`, `tdc.method="static"`); a bare word that is not valid TOML
/// is taken as a string, so `--set tdc.method=static` works too. An override of a key that does
/// not exist is reported like an unknown key in the file.
pub fn parse_with_overrides(
    text: &str,
    path: &Path,
    sets: &[String],
) -> Result<RawConfig, LoadError> {
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e: toml_edit::TomlError| {
        let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
        LoadError::Syntax {
            path: path.to_owned(),
            line,
            column,
            message: e.message().to_string(),
        }
    })?;
    let mut set_keys = Vec::new();
    for arg in sets {
        let (key, value) = apply(&mut doc, arg)?;
        set_keys.push((key, value, arg.clone()));
    }
    let effective = doc.to_string();
    let de = toml::Deserializer::new(&effective);
    serde_path_to_error::deserialize::<_, RawConfig>(de).map_err(|err| {
        let key = err.path().to_string();
        let inner = err.into_inner();
        let line = inner
            .span()
            .map(|s| line_col(&effective, s.start).0)
            .unwrap_or(0);
        let message = inner.message().to_string();
        let unknown_field = message
            .strip_prefix("unknown field `")
            .and_then(|m| m.split('`').next())
            .map(str::to_owned);
        let key = match (&unknown_field, key.as_str()) {
            (Some(f), "." | "") => f.clone(),
            (Some(f), k) if !k.ends_with(f.as_str()) => format!("{k}.{f}"),
            _ => key,
        };
        if let Some((_, _, arg)) = set_keys.iter().find(|(k, _, _)| *k == key) {
            return LoadError::Override {
                arg: arg.clone(),
                message,
            };
        }
        LoadError::Key {
            path: path.to_owned(),
            line,
            key,
            message,
        }
    })
}

/// Applies one `key.path=value` to the document; returns the key and the value text.
fn apply(doc: &mut toml_edit::DocumentMut, arg: &str) -> Result<(String, String), LoadError> {
    let bad = |message: &str| LoadError::Override {
        arg: arg.to_owned(),
        message: message.to_owned(),
    };
    let (key, value_text) = arg
        .split_once('=')
        .ok_or_else(|| bad("expected key.path=value"))?;
    let key = key.trim();
    let value_text = value_text.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(bad("the key path is empty or has an empty part"));
    }
    let value: toml_edit::Value = value_text
        .parse()
        .or_else(|_| format!("{value_text:?}").parse())
        .map_err(|_| bad("the value is not a TOML value"))?;
    let parts: Vec<&str> = key.split('.').collect();
    let mut item = doc.as_item_mut();
    for part in &parts[..parts.len() - 1] {
        let table = item
            .as_table_like_mut()
            .ok_or_else(|| bad(&format!("`{part}` is inside a value that is not a table")))?;
        if table.get(part).is_none() {
            table.insert(part, toml_edit::Item::Table(toml_edit::Table::new()));
        }
        item = table.get_mut(part).expect("inserted above");
    }
    let table = item
        .as_table_like_mut()
        .ok_or_else(|| bad("the parent of the key is not a table"))?;
    table.insert(parts[parts.len() - 1], toml_edit::Item::Value(value));
    Ok((key.to_owned(), value_text.to_owned()))
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before.len(), |i| before.len() - i - 1)
        + 1;
    (line, column)
}
