//! The standard ROS 2 command line (`--ros-args --params-file F -p n:=v -r from:=to ...`) and
//! name resolution: node name and namespace remaps, relative topic names, topic remaps.

use std::path::PathBuf;

use crate::ros::params::{self, Choice, LogLevel, NodeParams, Override, ParamError};

/// Why a command line or a name was refused.
#[derive(Debug, thiserror::Error)]
pub enum ArgsError {
    #[error("{0}")]
    Usage(String),
    /// A node, namespace or topic name, or a remap rule: what it is and what is wrong with it.
    #[error("{what}: {problem}")]
    Name { what: String, problem: String },
    #[error(transparent)]
    Param(#[from] ParamError),
}

type Result<T> = std::result::Result<T, ArgsError>;

fn usage(text: String) -> ArgsError {
    ArgsError::Usage(text)
}

fn name_error(what: impl Into<String>, problem: impl Into<String>) -> ArgsError {
    ArgsError::Name { what: what.into(), problem: problem.into() }
}

pub const DEFAULT_NODE_NAME: &str = "grasp_pose_gen";

/// The ROS arguments of one invocation, in the order given.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    pub params_files: Vec<PathBuf>,
    /// `-p name:=value`, the value still as text.
    pub param_overrides: Vec<(String, String)>,
    /// `-r from:=to` that are not `__node`/`__ns`.
    pub remaps: Vec<(String, String)>,
    pub node_name: Option<String>,
    pub namespace: Option<String>,
    pub log_level: Option<LogLevel>,
    pub disable_rosout: bool,
}

/// Parses the arguments after the subcommand. Everything must sit inside `--ros-args` sections
/// (ended by `--`); the node takes no other arguments.
pub fn parse_ros_args(args: &[String]) -> Result<RosArgs> {
    let mut out = RosArgs::default();
    let mut in_ros = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--ros-args" {
            in_ros = true;
            continue;
        }
        if !in_ros {
            return Err(usage(format!(
                "unexpected argument {a:?}: the node takes only ROS arguments, after --ros-args"
            )));
        }
        let mut value =
            |flag: &str| it.next().cloned().ok_or_else(|| usage(format!("{flag} needs a value")));
        match a.as_str() {
            "--" => in_ros = false,
            "--params-file" => out.params_files.push(PathBuf::from(value(a)?)),
            "-p" | "--param" => {
                let v = value(a)?;
                let (n, t) = split_assignment(&v).map_err(|p| name_error(format!("{a} {v}"), p))?;
                out.param_overrides.push((n, t));
            }
            "-r" | "--remap" => {
                let v = value(a)?;
                out.add_remap(&v).map_err(|p| name_error(format!("{a} {v}"), p))?;
            }
            "--log-level" => {
                let v = value(a)?;
                // `--log-level name:=level` addresses one logger; this node has one.
                let level = v.rsplit_once(":=").map(|(_, l)| l).unwrap_or(&v);
                out.log_level =
                    Some(LogLevel::from_name(level).ok_or_else(|| usage(format!("--log-level {v}: unknown level {level:?}")))?);
            }
            "--disable-rosout-logs" => out.disable_rosout = true,
            "--enable-rosout-logs" => out.disable_rosout = false,
            other => {
                return Err(usage(format!(
                    "unsupported ROS argument {other:?} (supported: --params-file, -p/--param, -r/--remap, --log-level, --disable-rosout-logs)"
                )))
            }
        }
    }
    Ok(out)
}

fn split_assignment(s: &str) -> std::result::Result<(String, String), &'static str> {
    let (name, value) = s.split_once(":=").ok_or("expected name:=value")?;
    if name.is_empty() {
        return Err("the name before := is empty");
    }
    Ok((name.to_string(), value.to_string()))
}

impl RosArgs {
    fn add_remap(&mut self, rule: &str) -> std::result::Result<(), &'static str> {
        let (from, to) = split_assignment(rule)?;
        // `node:from:=to` applies only to the node of that name
        let (target, from) = match from.split_once(':') {
            Some((node, f)) => (Some(node.to_string()), f.to_string()),
            None => (None, from),
        };
        let applies = |name: &str| target.as_deref().is_none_or(|t| t == name);
        match from.as_str() {
            "__node" | "__name"
                if applies(self.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME)) =>
            {
                self.node_name = Some(to)
            }
            "__ns" if applies(self.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME)) => {
                self.namespace = Some(to)
            }
            "__node" | "__name" | "__ns" => {}
            _ => {
                if target
                    .as_deref()
                    .is_none_or(|t| t == self.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME))
                {
                    self.remaps.push((from, to))
                }
            }
        }
        Ok(())
    }

    pub fn node_name(&self) -> &str {
        self.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME)
    }

    /// The namespace, absolute, without a trailing slash (`/` for the root).
    pub fn namespace(&self) -> Result<String> {
        let ns = self.namespace.as_deref().unwrap_or("/");
        let ns = if ns.starts_with('/') { ns.to_string() } else { format!("/{ns}") };
        let ns = if ns.len() > 1 { ns.trim_end_matches('/').to_string() } else { ns };
        check_tokens(&ns, &format!("namespace {ns:?}"))?;
        Ok(ns)
    }

    pub fn node_fqn(&self) -> Result<String> {
        Ok(join(&self.namespace()?, self.node_name()))
    }

    /// The node parameters: params files in order, then `-p` overrides, then `--log-level`.
    pub fn node_params(&self) -> Result<NodeParams> {
        let fqn = self.node_fqn()?;
        let mut overrides = Vec::new();
        for f in &self.params_files {
            overrides.extend(params::params_file_overrides(f, &fqn)?);
        }
        for (name, text) in &self.param_overrides {
            let value = params::parse_value_text(text)?;
            overrides.push(Override { name: name.clone(), value, source: "-p".into() });
        }
        let mut p = NodeParams::from_overrides(&overrides)?;
        if let Some(level) = self.log_level {
            p.log_level = level;
        }
        Ok(p)
    }

    /// The fully qualified name of one of the node's topics, after remapping (rcl's rules: both
    /// sides of a rule are resolved against the node's namespace before they are compared).
    pub fn resolve_topic(&self, name: &str) -> Result<String> {
        let ns = self.namespace()?;
        let node = self.node_name();
        let resolved = expand(name, &ns, node)?;
        for (from, to) in &self.remaps {
            let in_rule = |e: ArgsError| name_error(format!("remap {from}:={to}"), e.to_string());
            if expand(from, &ns, node).map_err(in_rule)? == resolved {
                return expand(to, &ns, node).map_err(in_rule);
            }
        }
        Ok(resolved)
    }
}

fn join(ns: &str, name: &str) -> String {
    if ns == "/" {
        format!("/{name}")
    } else {
        format!("{ns}/{name}")
    }
}

/// A topic name made absolute: `~` is the node's own name, relative names sit in the namespace.
fn expand(name: &str, ns: &str, node: &str) -> Result<String> {
    let full = if let Some(rest) = name.strip_prefix('~') {
        let base = join(ns, node);
        match rest.strip_prefix('/') {
            Some(r) => join(&base, r),
            None if rest.is_empty() => base,
            None => {
                return Err(name_error(
                    format!("topic name {name:?}"),
                    "`~` must be followed by `/`",
                ))
            }
        }
    } else if name.starts_with('/') {
        name.to_string()
    } else {
        join(ns, name)
    };
    check_tokens(&full, &format!("topic name {name:?}"))?;
    if full == "/" {
        return Err(name_error(format!("topic name {name:?}"), "empty"));
    }
    Ok(full)
}

/// ROS name tokens: letters, digits and underscores, not starting with a digit, no empty token.
fn check_tokens(abs: &str, what: &str) -> Result<()> {
    let bad = |problem: String| Err(name_error(what, problem));
    if abs == "/" {
        return Ok(());
    }
    // a namespace of slashes alone ("//") is trimmed to nothing: its one token is then empty
    for tok in abs.strip_prefix('/').unwrap_or(abs).split('/') {
        if tok.is_empty() {
            return bad("empty name token (repeated or trailing `/`)".into());
        }
        if tok.starts_with(|c: char| c.is_ascii_digit()) {
            return bad(format!("token {tok:?} starts with a digit"));
        }
        if let Some(c) = tok.chars().find(|c| !(c.is_ascii_alphanumeric() || *c == '_')) {
            return bad(format!("token {tok:?} holds {c:?}"));
        }
        if tok.contains("__") {
            return bad(format!("token {tok:?} holds a repeated underscore"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Vec<String> {
        s.split_whitespace().map(str::to_string).collect()
    }

    #[test]
    fn standard_command_line() {
        let a = parse_ros_args(&args(
            "--ros-args --params-file p.yaml -p num_samples:=4 -r __ns:=/robot -r __node:=gen -r object/pose:=/cam/pose --log-level warn",
        ))
        .unwrap();
        assert_eq!(a.params_files, vec![PathBuf::from("p.yaml")]);
        assert_eq!(a.param_overrides, vec![("num_samples".into(), "4".into())]);
        assert_eq!(a.node_fqn().unwrap(), "/robot/gen");
        assert_eq!(a.resolve_topic("object/pose").unwrap(), "/cam/pose");
        assert_eq!(a.resolve_topic("object/box").unwrap(), "/robot/object/box");
        assert_eq!(a.log_level, Some(LogLevel::Warn));
    }

    #[test]
    fn remaps_resolve_both_sides_in_the_namespace() {
        let a = parse_ros_args(&args(
            "--ros-args -r __ns:=/r -r grasp/hands:=out/hands -r /r/object/box:=box",
        ))
        .unwrap();
        assert_eq!(a.resolve_topic("grasp/hands").unwrap(), "/r/out/hands");
        assert_eq!(a.resolve_topic("object/box").unwrap(), "/r/box");
        assert_eq!(a.resolve_topic("~/debug").unwrap(), "/r/grasp_pose_gen/debug");
    }

    #[test]
    fn node_specific_remaps() {
        let a = parse_ros_args(&args(
            "--ros-args -r other:__ns:=/x -r grasp_pose_gen:object/pose:=p -r other:object/box:=b",
        ))
        .unwrap();
        assert_eq!(a.node_fqn().unwrap(), "/grasp_pose_gen");
        assert_eq!(a.resolve_topic("object/pose").unwrap(), "/p");
        assert_eq!(a.resolve_topic("object/box").unwrap(), "/object/box");
    }

    #[test]
    fn bad_arguments_are_errors() {
        assert!(parse_ros_args(&args("stray")).is_err());
        assert!(parse_ros_args(&args("--ros-args -p novalue")).is_err());
        assert!(parse_ros_args(&args("--ros-args -p")).is_err());
        assert!(parse_ros_args(&args("--ros-args --enclave /x")).is_err());
        assert!(parse_ros_args(&args("--ros-args --log-level shouty")).is_err());
        assert!(parse_ros_args(&args("--ros-args -- stray")).is_err());
        let a = parse_ros_args(&args("--ros-args -r __ns:=/bad-ns")).unwrap();
        assert!(a.namespace().is_err());
        let a = parse_ros_args(&args("--ros-args -r object/pose:=/a//b")).unwrap();
        assert!(a.resolve_topic("object/pose").is_err());
    }

    #[test]
    fn namespaces_are_normalised() {
        let a = parse_ros_args(&args("--ros-args -r __ns:=robot/")).unwrap();
        assert_eq!(a.namespace().unwrap(), "/robot");
        assert_eq!(parse_ros_args(&[]).unwrap().node_fqn().unwrap(), "/grasp_pose_gen");
    }

    #[test]
    fn minus_p_overrides_the_params_file() {
        let dir = std::env::temp_dir().join(format!("gpg_args_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("p.yaml");
        std::fs::write(
            &f,
            "grasp_pose_gen:\n  ros__parameters:\n    num_samples: 4\n    seed: 9\n",
        )
        .unwrap();
        let a = parse_ros_args(&args(&format!(
            "--ros-args -p num_samples:=2 --params-file {}",
            f.display()
        )))
        .unwrap();
        let p = a.node_params().unwrap();
        assert_eq!((p.num_samples, p.seed), (2, 9));
        let missing =
            parse_ros_args(&args("--ros-args --params-file /nonexistent/p.yaml")).unwrap();
        let e = format!("{:#}", missing.node_params().unwrap_err());
        assert!(e.contains("/nonexistent/p.yaml"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
