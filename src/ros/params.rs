//! The node's parameters: defaults, ROS 2 params files (`node: ros__parameters: ...`, wildcards and
//! namespaces as rcl matches them), `-p name:=value` overrides, and the typed, checked result.
//!
//! As in rclcpp, params files apply first (in command-line order, later entries overriding earlier
//! ones) and `-p` overrides last. Values are parsed as YAML, as rcl does for `-p`.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context as _, Result};
use ros2_client::ParameterValue;
use serde_yaml::Value;

use crate::layout::MANO_BETAS_DIM;
use crate::sampler::DEFAULT_OVERSAMPLE;

/// The camera-frame convention of the input (and therefore of the output).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputConvention {
    /// x right, y up, camera looking down -z: HO-3D's frame, the model's own.
    OpenGl,
    /// ROS camera optical frame: x right, y down, z forward.
    Optical,
}

impl InputConvention {
    fn parse(s: &str) -> Option<Self> {
        match s {
            "opengl" => Some(Self::OpenGl),
            "optical" => Some(Self::Optical),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::OpenGl => "opengl",
            Self::Optical => "optical",
        }
    }
}

/// DDS reliability of every topic the node creates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QosReliability {
    Reliable,
    BestEffort,
}

impl QosReliability {
    fn parse(s: &str) -> Option<Self> {
        match s {
            "reliable" => Some(Self::Reliable),
            "best_effort" => Some(Self::BestEffort),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Reliable => "reliable",
            Self::BestEffort => "best_effort",
        }
    }
}

/// Severity threshold of the node's log (stderr and /rosout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum LogLevel {
    Debug,
    Info,
    Warn,
    Error,
}

impl LogLevel {
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "debug" => Some(Self::Debug),
            "info" => Some(Self::Info),
            "warn" | "warning" => Some(Self::Warn),
            "error" | "fatal" => Some(Self::Error),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Debug => "debug",
            Self::Info => "info",
            Self::Warn => "warn",
            Self::Error => "error",
        }
    }
    pub fn tracing_level(self) -> tracing::Level {
        match self {
            Self::Debug => tracing::Level::DEBUG,
            Self::Info => tracing::Level::INFO,
            Self::Warn => tracing::Level::WARN,
            Self::Error => tracing::Level::ERROR,
        }
    }
}

/// Every parameter of the node, typed and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeParams {
    /// Model directory, relative to the working directory unless absolute.
    pub model_path: PathBuf,
    pub num_samples: usize,
    /// Draws per published grasp: num_samples representatives of num_samples x oversample
    /// draws (1: the draws themselves).
    pub oversample: usize,
    pub seed: u64,
    pub input_convention: InputConvention,
    /// 0 pairs pose and box by exact stamp; > 0 pairs stamps at most this many seconds apart.
    pub sync_slop: f64,
    /// Seconds a message may wait for its partner before it is dropped.
    pub sync_timeout: f64,
    /// Capacity of each pairing queue and of the decode queue.
    pub queue_size: usize,
    pub qos_reliability: QosReliability,
    pub qos_depth: usize,
    pub mano_betas: [f32; MANO_BETAS_DIM],
    pub log_level: LogLevel,
    /// Largest distance (m) of any box corner from the pose position.
    pub max_box_offset: f64,
    /// Seconds between stats lines; 0 turns them off.
    pub stats_period: f64,
    /// Most MarkerArrays per second of input stamp time; 0 draws markers for every answer.
    pub markers_max_rate: f64,
    /// ROS's built-in parameter, accepted so that shared params files work. The node's output
    /// stamps are its inputs' stamps, so it changes nothing here.
    pub use_sim_time: bool,
}

/// The names of the parameters, in the order they are declared.
pub const PARAMETER_NAMES: [&str; 16] = [
    "model_path",
    "num_samples",
    "oversample",
    "seed",
    "input_convention",
    "sync_slop",
    "sync_timeout",
    "queue_size",
    "qos_reliability",
    "qos_depth",
    "mano_betas",
    "log_level",
    "max_box_offset",
    "stats_period",
    "markers_max_rate",
    "use_sim_time",
];

/// Limits that keep a typo from exhausting memory or the decoder.
const MAX_NUM_SAMPLES: usize = 1024;
const MAX_QUEUE: usize = 100_000;
const MAX_OVERSAMPLE: usize = 16;

impl Default for NodeParams {
    fn default() -> Self {
        Self {
            model_path: PathBuf::from("models/default"),
            num_samples: 16,
            oversample: DEFAULT_OVERSAMPLE,
            seed: 0,
            input_convention: InputConvention::OpenGl,
            sync_slop: 0.0,
            sync_timeout: 1.0,
            queue_size: 64,
            qos_reliability: QosReliability::Reliable,
            qos_depth: 10,
            mano_betas: [0.0; MANO_BETAS_DIM],
            log_level: LogLevel::Info,
            max_box_offset: 0.5,
            stats_period: 10.0,
            markers_max_rate: 30.0,
            use_sim_time: false,
        }
    }
}

/// One parameter value and where it came from (for error messages).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub name: String,
    pub value: Value,
    pub source: String,
}

impl NodeParams {
    /// Applies overrides in order over the defaults; unknown names are an error naming the source.
    pub fn from_overrides(overrides: &[Override]) -> Result<NodeParams> {
        let mut p = NodeParams::default();
        for o in overrides {
            p.apply(o).with_context(|| format!("{}: parameter {}", o.source, o.name))?;
        }
        Ok(p)
    }

    fn apply(&mut self, o: &Override) -> Result<()> {
        let v = &o.value;
        match o.name.as_str() {
            "model_path" => self.model_path = PathBuf::from(string(v)?),
            "num_samples" => self.num_samples = integer_in(v, 1, MAX_NUM_SAMPLES)?,
            "oversample" => self.oversample = integer_in(v, 1, MAX_OVERSAMPLE)?,
            "seed" => self.seed = integer_in(v, 0, i64::MAX as usize)? as u64,
            "input_convention" => {
                let s = string(v)?;
                self.input_convention =
                    InputConvention::parse(&s).ok_or_else(|| anyhow!("expected opengl or optical, got {s:?}"))?
            }
            "sync_slop" => self.sync_slop = finite_at_least(v, 0.0)?,
            "sync_timeout" => self.sync_timeout = positive(v)?,
            "queue_size" => self.queue_size = integer_in(v, 1, MAX_QUEUE)?,
            "qos_reliability" => {
                let s = string(v)?;
                self.qos_reliability = QosReliability::parse(&s)
                    .ok_or_else(|| anyhow!("expected reliable or best_effort, got {s:?}"))?
            }
            "qos_depth" => self.qos_depth = integer_in(v, 1, MAX_QUEUE)?,
            "mano_betas" => self.mano_betas = betas(v)?,
            "log_level" => {
                let s = string(v)?;
                self.log_level =
                    LogLevel::parse(&s).ok_or_else(|| anyhow!("expected debug, info, warn or error, got {s:?}"))?
            }
            "max_box_offset" => self.max_box_offset = positive(v)?,
            "stats_period" => self.stats_period = finite_at_least(v, 0.0)?,
            "markers_max_rate" => self.markers_max_rate = finite_at_least(v, 0.0)?,
            "use_sim_time" => {
                self.use_sim_time = v.as_bool().ok_or_else(|| anyhow!("expected true or false, got {}", describe(v)))?
            }
            _ => bail!("unknown parameter (this node has: {})", PARAMETER_NAMES.join(", ")),
        }
        Ok(())
    }

    /// The parameters as ROS parameter values, for declaration (so `ros2 param get` answers them).
    pub fn to_ros_parameters(&self) -> Vec<(&'static str, ParameterValue)> {
        use ParameterValue::*;
        vec![
            ("model_path", String(self.model_path.display().to_string())),
            ("num_samples", Integer(self.num_samples as i64)),
            ("oversample", Integer(self.oversample as i64)),
            ("seed", Integer(self.seed as i64)),
            ("input_convention", String(self.input_convention.name().into())),
            ("sync_slop", Double(self.sync_slop)),
            ("sync_timeout", Double(self.sync_timeout)),
            ("queue_size", Integer(self.queue_size as i64)),
            ("qos_reliability", String(self.qos_reliability.name().into())),
            ("qos_depth", Integer(self.qos_depth as i64)),
            ("mano_betas", DoubleArray(self.mano_betas.iter().map(|b| *b as f64).collect())),
            ("log_level", String(self.log_level.name().into())),
            ("max_box_offset", Double(self.max_box_offset)),
            ("stats_period", Double(self.stats_period)),
            ("markers_max_rate", Double(self.markers_max_rate)),
            ("use_sim_time", Boolean(self.use_sim_time)),
        ]
    }
}

fn describe(v: &Value) -> String {
    serde_yaml::to_string(v).map(|s| s.trim().to_string()).unwrap_or_else(|_| format!("{v:?}"))
}

fn string(v: &Value) -> Result<String> {
    match v {
        Value::String(s) => Ok(s.clone()),
        other => bail!("expected a string, got {}", describe(other)),
    }
}

fn integer_in(v: &Value, min: usize, max: usize) -> Result<usize> {
    let n = v.as_i64().ok_or_else(|| anyhow!("expected an integer, got {}", describe(v)))?;
    if n < min as i64 || n as u64 > max as u64 {
        bail!("expected an integer from {min} to {max}, got {n}");
    }
    Ok(n as usize)
}

/// A float; integers are accepted too (`sync_slop: 0`), as nobody means anything else by them.
fn float(v: &Value) -> Result<f64> {
    let x = v.as_f64().ok_or_else(|| anyhow!("expected a number, got {}", describe(v)))?;
    if !x.is_finite() {
        bail!("expected a finite number, got {x}");
    }
    Ok(x)
}

fn finite_at_least(v: &Value, min: f64) -> Result<f64> {
    let x = float(v)?;
    if x < min {
        bail!("expected a number >= {min}, got {x}");
    }
    Ok(x)
}

fn positive(v: &Value) -> Result<f64> {
    let x = float(v)?;
    if x <= 0.0 {
        bail!("expected a number > 0, got {x}");
    }
    Ok(x)
}

fn betas(v: &Value) -> Result<[f32; MANO_BETAS_DIM]> {
    let Value::Sequence(items) = v else { bail!("expected a list of {MANO_BETAS_DIM} numbers, got {}", describe(v)) };
    if items.len() != MANO_BETAS_DIM {
        bail!("expected {MANO_BETAS_DIM} numbers, got {}", items.len());
    }
    let mut out = [0f32; MANO_BETAS_DIM];
    for (k, (slot, item)) in out.iter_mut().zip(items).enumerate() {
        *slot = float(item).with_context(|| format!("element {k}"))? as f32;
    }
    Ok(out)
}

/// Parses a `-p name:=value` value as rcl does: as a YAML value.
pub fn parse_value_text(text: &str) -> Result<Value> {
    serde_yaml::from_str(text).map_err(|e| anyhow!("value {text:?} is not valid YAML: {e}"))
}

/// The parameters a params file gives the node of fully qualified name `node_fqn` (e.g.
/// `/robot/grasp_pose_gen`), in file order. An unknown name in a section addressed to this node
/// is reported by `from_overrides`; one under a section whose last token is a wildcard (`/**`,
/// `/robot/*`) may belong to another node and is skipped.
pub fn params_file_overrides(path: &Path, node_fqn: &str) -> Result<Vec<Override>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("params file {}", path.display()))?;
    parse_params_yaml(&text, node_fqn, &path.display().to_string())
}

/// [`params_file_overrides`] on text; `source` names it in errors.
pub fn parse_params_yaml(text: &str, node_fqn: &str, source: &str) -> Result<Vec<Override>> {
    let doc: Value = serde_yaml::from_str(text).map_err(|e| anyhow!("params file {source}: not YAML: {e}"))?;
    let Value::Mapping(root) = doc else {
        bail!("params file {source}: expected a mapping of node names to ros__parameters");
    };
    let mut out = Vec::new();
    let mut sections = Vec::new();
    collect_sections(&root, &mut Vec::new(), &mut sections).with_context(|| format!("params file {source}"))?;
    for (pattern, params) in sections {
        if !node_pattern_matches(&pattern, node_fqn) {
            continue;
        }
        // a section whose last name token is a wildcard may address other nodes too
        let wildcard = pattern.rsplit('/').next().is_some_and(|last| last.contains('*'));
        let mut flat = Vec::new();
        flatten(params, "", &mut flat);
        for (name, value) in flat {
            if wildcard && !PARAMETER_NAMES.contains(&name.as_str()) {
                continue;
            }
            out.push(Override { name, value, source: format!("params file {source} ({pattern})") });
        }
    }
    Ok(out)
}

/// Finds every `ros__parameters` mapping and the node-name path leading to it.
fn collect_sections<'a>(map: &'a serde_yaml::Mapping, path: &mut Vec<String>, out: &mut Vec<(String, &'a Value)>) -> Result<()> {
    for (key, value) in map {
        let key = key.as_str().ok_or_else(|| anyhow!("node name {} is not a string", describe(key)))?;
        if key == "ros__parameters" {
            if path.is_empty() {
                bail!("ros__parameters must sit under a node name");
            }
            out.push((join_node_path(path), value));
            continue;
        }
        let Value::Mapping(inner) = value else {
            bail!("{key}: expected a mapping with ros__parameters, got {}", describe(value));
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
    let parts: Vec<&str> = path.iter().flat_map(|p| p.split('/')).filter(|s| !s.is_empty()).collect();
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

/// rcl's node-name matching: `**` spans any number of name tokens, `*` any characters within one.
pub fn node_pattern_matches(pattern: &str, node_fqn: &str) -> bool {
    let pat: Vec<&str> = pattern.split('/').filter(|s| !s.is_empty()).collect();
    let name: Vec<&str> = node_fqn.split('/').filter(|s| !s.is_empty()).collect();
    tokens_match(&pat, &name)
}

fn tokens_match(pat: &[&str], name: &[&str]) -> bool {
    match pat.split_first() {
        None => name.is_empty(),
        Some((&"**", rest)) => (0..=name.len()).any(|k| tokens_match(rest, &name[k..])),
        Some((p, rest)) => match name.split_first() {
            Some((n, name_rest)) => glob(p.as_bytes(), n.as_bytes()) && tokens_match(rest, name_rest),
            None => false,
        },
    }
}

fn glob(p: &[u8], s: &[u8]) -> bool {
    match p.split_first() {
        None => s.is_empty(),
        Some((b'*', rest)) => (0..=s.len()).any(|k| glob(rest, &s[k..])),
        Some((c, rest)) => s.first() == Some(c) && glob(rest, &s[1..]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "
/**:
  ros__parameters:
    use_sim_time: false
    seed: 3
    other_nodes_param: 1
grasp_pose_gen:
  ros__parameters:
    num_samples: 4
    sync_slop: 0
    mano_betas: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9.5]
robot:
  grasp_pose_gen:
    ros__parameters:
      num_samples: 8
      input_convention: optical
";

    #[test]
    fn sections_match_as_rcl_matches_them() {
        let root = parse_params_yaml(FILE, "/grasp_pose_gen", "f.yaml").unwrap();
        let p = NodeParams::from_overrides(&root).unwrap();
        assert_eq!((p.seed, p.num_samples, p.input_convention), (3, 4, InputConvention::OpenGl));
        assert_eq!(p.mano_betas[9], 9.5);

        let ns = parse_params_yaml(FILE, "/robot/grasp_pose_gen", "f.yaml").unwrap();
        let p = NodeParams::from_overrides(&ns).unwrap();
        assert_eq!((p.seed, p.num_samples, p.input_convention), (3, 8, InputConvention::Optical));

        let other = parse_params_yaml(FILE, "/robot/other", "f.yaml").unwrap();
        assert_eq!(NodeParams::from_overrides(&other).unwrap().num_samples, 16);

        // a section naming this node under any namespace still catches typos
        let typo = "/**/grasp_pose_gen:\n  ros__parameters:\n    num_sampels: 4\n";
        let o = parse_params_yaml(typo, "/robot/grasp_pose_gen", "f.yaml").unwrap();
        assert!(NodeParams::from_overrides(&o).is_err());
    }

    #[test]
    fn wildcards() {
        assert!(node_pattern_matches("/**", "/a/b/c"));
        assert!(node_pattern_matches("/**/node", "/node"));
        assert!(node_pattern_matches("/**/node", "/a/b/node"));
        assert!(node_pattern_matches("/a/*", "/a/node"));
        assert!(!node_pattern_matches("/a/*", "/a/b/node"));
        assert!(node_pattern_matches("/grasp_*", "/grasp_pose_gen"));
        assert!(!node_pattern_matches("node", "/ns/node"));
    }

    #[test]
    fn bad_values_name_the_source_and_parameter() {
        let text = "grasp_pose_gen:\n  ros__parameters:\n    num_samples: 0\n";
        let o = parse_params_yaml(text, "/grasp_pose_gen", "p.yaml").unwrap();
        let e = format!("{:#}", NodeParams::from_overrides(&o).unwrap_err());
        assert!(e.contains("p.yaml") && e.contains("num_samples") && e.contains("got 0"), "{e}");

        let text = "grasp_pose_gen:\n  ros__parameters:\n    num_sampels: 4\n";
        let o = parse_params_yaml(text, "/grasp_pose_gen", "p.yaml").unwrap();
        let e = format!("{:#}", NodeParams::from_overrides(&o).unwrap_err());
        assert!(e.contains("num_sampels") && e.contains("unknown parameter"), "{e}");

        for (name, value) in [
            ("mano_betas", "[1, 2]"),
            ("input_convention", "sideways"),
            ("qos_reliability", "maybe"),
            ("sync_timeout", "0"),
            ("sync_slop", "-1"),
            ("seed", "-1"),
            ("model_path", "3"),
            ("log_level", "loud"),
        ] {
            let o = Override { name: name.into(), value: parse_value_text(value).unwrap(), source: "-p".into() };
            assert!(NodeParams::from_overrides(&[o]).is_err(), "{name}:={value} was accepted");
        }
    }

    #[test]
    fn malformed_files_are_errors() {
        assert!(parse_params_yaml("a: [1", "/n", "x").is_err());
        assert!(parse_params_yaml("ros__parameters: {a: 1}", "/n", "x").is_err());
        assert!(parse_params_yaml("- 1\n- 2", "/n", "x").is_err());
        assert!(parse_params_yaml("n: 3", "/n", "x").is_err());
    }

    #[test]
    fn nested_parameters_get_dotted_names() {
        let o = parse_params_yaml("n:\n  ros__parameters:\n    a:\n      b: 1\n", "/n", "x").unwrap();
        assert_eq!(o[0].name, "a.b");
    }

    #[test]
    fn defaults_declare_every_parameter() {
        let names: Vec<&str> = NodeParams::default().to_ros_parameters().iter().map(|(n, _)| *n).collect();
        assert_eq!(names, PARAMETER_NAMES);
    }
}
