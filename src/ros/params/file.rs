//! ROS 2 params files (`node: ros__parameters: ...`, wildcards and namespaces as rcl matches them)
//! and `-p name:=value` texts, read into [`Override`]s in command-line order.

use std::path::Path;

use serde_yaml::Value;

use super::value::ValueProblem;
use super::{describe, ParamError, PARAMETERS};

/// One parameter value and where it came from (for error messages).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub name: String,
    pub value: Value,
    pub source: String,
}

/// Parses a `-p name:=value` value as rcl does: as a YAML value.
pub fn parse_value_text(text: &str) -> Result<Value, ParamError> {
    let problem = |problem: String| ParamError::Text { text: text.to_string(), problem };
    check_nesting(text).map_err(|e| problem(e.0))?;
    serde_yaml::from_str(text).map_err(|e| problem(e.to_string()))
}

/// The parameters a params file gives the node of fully qualified name `node_fqn` (e.g.
/// `/robot/grasp_pose_gen`), in file order. An unknown name in a section addressed to this node
/// is reported by `from_overrides`; one under a section whose last token is a wildcard (`/**`,
/// `/robot/*`) may belong to another node and is skipped.
pub fn params_file_overrides(path: &Path, node_fqn: &str) -> Result<Vec<Override>, ParamError> {
    let file = || path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| ParamError::File { file: file(), problem: e.to_string() })?;
    parse_params_yaml(&text, node_fqn, &path.display().to_string())
}

/// [`params_file_overrides`] on text; `source` names it in errors.
pub fn parse_params_yaml(
    text: &str,
    node_fqn: &str,
    source: &str,
) -> Result<Vec<Override>, ParamError> {
    let error = |problem: String| ParamError::File { file: source.to_string(), problem };
    check_nesting(text).map_err(|e| error(e.0))?;
    let doc: Value = serde_yaml::from_str(text).map_err(|e| error(format!("not YAML: {e}")))?;
    let Value::Mapping(root) = doc else {
        return Err(error("expected a mapping of node names to ros__parameters".into()));
    };
    let mut out = Vec::new();
    let mut sections = Vec::new();
    collect_sections(&root, &mut Vec::new(), &mut sections).map_err(|e| error(e.0))?;
    for (pattern, params) in sections {
        if !node_pattern_matches(&pattern, node_fqn) {
            continue;
        }
        // a section whose last name token is a wildcard may address other nodes too
        let wildcard = pattern.rsplit('/').next().is_some_and(|last| last.contains('*'));
        let mut flat = Vec::new();
        flatten(params, "", &mut flat);
        for (name, value) in flat {
            if wildcard && !PARAMETERS.iter().any(|p| p.name == name) {
                continue;
            }
            out.push(Override { name, value, source: format!("params file {source} ({pattern})") });
        }
    }
    Ok(out)
}

/// What is wrong with the layout of a params file.
struct SectionError(String);

/// Finds every `ros__parameters` mapping and the node-name path leading to it.
fn collect_sections<'a>(
    map: &'a serde_yaml::Mapping,
    path: &mut Vec<String>,
    out: &mut Vec<(String, &'a Value)>,
) -> Result<(), SectionError> {
    for (key, value) in map {
        let key = key
            .as_str()
            .ok_or_else(|| SectionError(format!("node name {} is not a string", describe(key))))?;
        if key == "ros__parameters" {
            if path.is_empty() {
                return Err(SectionError("ros__parameters must sit under a node name".into()));
            }
            out.push((join_node_path(path), value));
            continue;
        }
        let Value::Mapping(inner) = value else {
            return Err(SectionError(format!(
                "{key}: expected a mapping with ros__parameters, got {}",
                describe(value)
            )));
        };
        path.push(key.to_string());
        collect_sections(inner, path, out)?;
        path.pop();
    }
    Ok(())
}

/// Joins nested YAML keys into a node name with a leading slash, as rcl does (`robot: node:` and
/// `/robot/node:` are the same section).
fn join_node_path(path: &[String]) -> String {
    let parts: Vec<&str> =
        path.iter().flat_map(|p| p.split('/')).filter(|s| !s.is_empty()).collect();
    format!("/{}", parts.join("/"))
}

/// Nested parameter mappings become dotted names, as in ROS.
fn flatten(v: &Value, prefix: &str, out: &mut Vec<(String, Value)>) {
    match v {
        Value::Mapping(m) => {
            for (k, inner) in m {
                let k = k.as_str().map(str::to_string).unwrap_or_else(|| describe(k));
                let name = if prefix.is_empty() { k } else { format!("{prefix}.{k}") };
                flatten(inner, &name, out);
            }
        }
        other => out.push((prefix.to_string(), other.clone())),
    }
}

/// Deepest flow nesting (`[`, `{`) a params file may have: real ones use two or three levels, and
/// the YAML parser takes time quadratic in the depth.
const MAX_FLOW_NESTING: usize = 64;

/// Refuses flow collections nested deeper than [`MAX_FLOW_NESTING`] (brackets inside quotes and
/// comments do not count).
fn check_nesting(text: &str) -> Result<(), ValueProblem> {
    let (mut depth, mut deepest) = (0usize, 0usize);
    for (number, line) in text.lines().enumerate() {
        let mut quote: Option<char> = None;
        for c in line.chars() {
            match (quote, c) {
                (Some(q), c) if c == q => quote = None,
                (Some(_), _) => {}
                (None, '"' | '\'') => quote = Some(c),
                (None, '#') => break,
                (None, '[' | '{') => {
                    depth += 1;
                    deepest = deepest.max(depth);
                    if deepest > MAX_FLOW_NESTING {
                        return Err(ValueProblem(format!("line {}: lists or mappings nested deeper than {MAX_FLOW_NESTING} levels", number + 1)));
                    }
                }
                (None, ']' | '}') => depth = depth.saturating_sub(1),
                _ => {}
            }
        }
    }
    Ok(())
}

/// rcl's node-name matching: `**` spans any number of name tokens, `*` any characters within one.
pub fn node_pattern_matches(pattern: &str, node_fqn: &str) -> bool {
    let pat: Vec<&str> = pattern.split('/').filter(|s| !s.is_empty()).collect();
    let name: Vec<&str> = node_fqn.split('/').filter(|s| !s.is_empty()).collect();
    tokens_match(&pat, &name)
}

/// Whether the name tokens match the pattern tokens. Dynamic programming over (pattern, name)
/// suffixes, so that a pattern of many `**` takes time linear in its length times the name's.
fn tokens_match(pat: &[&str], name: &[&str]) -> bool {
    // matches[j]: the pattern suffix after the current token matches name[j..]
    let mut matches: Vec<bool> = (0..=name.len()).map(|j| j == name.len()).collect();
    for p in pat.iter().rev() {
        let mut now = vec![false; name.len() + 1];
        for j in (0..=name.len()).rev() {
            now[j] = if *p == "**" {
                matches[j] || (j < name.len() && now[j + 1])
            } else {
                j < name.len() && glob(p.as_bytes(), name[j].as_bytes()) && matches[j + 1]
            };
        }
        matches = now;
    }
    matches[0]
}

/// `*` matches any run of characters. Greedy with backtracking to the last star only, which is
/// exact for a single wildcard kind and takes time linear in the lengths' product at worst.
fn glob(p: &[u8], s: &[u8]) -> bool {
    let (mut i, mut j) = (0, 0);
    let mut star: Option<(usize, usize)> = None;
    while j < s.len() {
        if i < p.len() && p[i] == b'*' {
            star = Some((i, j));
            i += 1;
        } else if i < p.len() && p[i] == s[j] {
            i += 1;
            j += 1;
        } else if let Some((si, sj)) = star {
            i = si + 1;
            j = sj + 1;
            star = Some((si, sj + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == b'*')
}
