//! The node's parameters, each declared once in [`node_parameters!`] (name, type, default, rule,
//! one-line description): the typed [`NodeParams`], its defaults, the checks of params files and
//! `-p` overrides, the ROS parameter values and descriptors (`ros2 param get/describe`), the
//! params file `params/grasp_pose_gen.yaml` and the README's table are all derived from it.
//!
//! As in rclcpp, params files apply first (in command-line order, later entries overriding earlier
//! ones) and `-p` overrides last. Values are parsed as YAML, as rcl does for `-p`.

mod file;
pub mod services;
mod value;

use std::path::PathBuf;

use ros2_client::ParameterValue;
use serde_yaml::Value;

pub use file::{
    node_pattern_matches, params_file_overrides, parse_params_yaml, parse_value_text, Override,
};
pub use value::{describe, ParamValue, ValueProblem};

use crate::layout::MANO_BETAS_DIM;
use crate::sampler::DEFAULT_OVERSAMPLE;

/// How a parameter's value is checked; also what `ros2 param describe` and the README say of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    /// An integer from `min` to `max`.
    Integer {
        min: i64,
        max: i64,
    },
    /// A finite number, at least `min`, or above it when `exclusive`.
    Number {
        min: f64,
        exclusive: bool,
    },
    /// Any string.
    Text,
    /// One of these words.
    OneOf(&'static [&'static str]),
    Boolean,
    /// Exactly `len` finite numbers.
    Numbers {
        len: usize,
    },
    /// A finite number from `min` (excluded when `min_exclusive`) to `max`.
    Range {
        min: f64,
        max: f64,
        min_exclusive: bool,
    },
}

impl Rule {
    /// The ROS parameter type name (`ros2 param describe`'s "Type").
    pub fn ros_type(&self) -> &'static str {
        match self {
            Rule::Integer { .. } => "integer",
            Rule::Number { .. } | Rule::Range { .. } => "double",
            Rule::Text | Rule::OneOf(_) => "string",
            Rule::Boolean => "bool",
            Rule::Numbers { .. } => "double array",
        }
    }

    /// The accepted values, in words.
    pub fn accepted(&self) -> String {
        match self {
            Rule::Integer { min, max } => format!("{min} to {max}"),
            Rule::Number { min, exclusive: false } => format!(">= {min}"),
            Rule::Number { min, exclusive: true } => format!("> {min}"),
            Rule::Text => "any string".into(),
            Rule::OneOf(words) => words.join(" | "),
            Rule::Boolean => "true | false".into(),
            Rule::Numbers { len } => format!("{len} numbers"),
            Rule::Range { min, max, min_exclusive: false } => format!("{min:?} to {max:?}"),
            Rule::Range { min, max, min_exclusive: true } => format!("> {min:?}, <= {max:?}"),
        }
    }
}

/// One declared parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSpec {
    pub name: &'static str,
    pub rule: Rule,
    /// One line: what it does and why.
    pub description: &'static str,
    /// `ros2 param set` changes it in the running node; the others are read at start-up.
    pub live: bool,
}

/// Why an override was refused.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    #[error("{origin}: parameter {name}: {problem}")]
    BadValue { origin: String, name: String, problem: String },
    #[error("{origin}: parameter {name}: unknown parameter (this node has: {known})")]
    Unknown { origin: String, name: String, known: String },
    #[error("params file {file}: {problem}")]
    File { file: String, problem: String },
    #[error("value {text:?} is not valid YAML: {problem}")]
    Text { text: String, problem: String },
}

/// Declares every parameter once: `/// description` then `name: type = default, rule;`, or
/// `name: type = default, rule, live;` for one that `ros2 param set` may change while the node runs.
macro_rules! node_parameters {
    (@live) => { false };
    (@live live) => { true };
    ($( #[doc = $doc:literal] $name:ident: $ty:ty = $default:expr, $rule:expr $(, $live:ident)?; )*) => {
        /// Every parameter of the node, typed and checked.
        #[derive(Debug, Clone, PartialEq)]
        pub struct NodeParams {
            $( #[doc = $doc] pub $name: $ty, )*
        }

        impl Default for NodeParams {
            fn default() -> Self {
                Self { $( $name: $default, )* }
            }
        }

        /// The declarations, in order.
        pub const PARAMETERS: &[ParamSpec] = &[
            $( ParamSpec {
                name: stringify!($name),
                rule: $rule,
                description: $doc.trim_ascii(),
                live: node_parameters!(@live $($live)?),
            }, )*
        ];

        impl NodeParams {
            /// Sets one parameter from a YAML value; `Ok(false)` when no parameter has that name.
            pub fn set(&mut self, name: &str, v: &Value) -> Result<bool, value::ValueProblem> {
                match name {
                    $( stringify!($name) => self.$name = <$ty as ParamValue>::parse(v, &$rule)?, )*
                    _ => return Ok(false),
                }
                Ok(true)
            }

            /// The parameters as ROS parameter values, in declaration order.
            pub fn to_ros_parameters(&self) -> Vec<(&'static str, ParameterValue)> {
                vec![ $( (stringify!($name), self.$name.to_ros()), )* ]
            }
        }
    };
}

/// Limits that keep a typo from exhausting memory or the decoder.
pub const MAX_NUM_SAMPLES: i64 = 1024;
const MAX_QUEUE: i64 = 100_000;
const MAX_OVERSAMPLE: i64 = 16;
const MAX_DECODE_THREADS: i64 = 64;
const MAX_REFINE_STEPS: i64 = 1000;
const NON_NEGATIVE: Rule = Rule::Number { min: 0.0, exclusive: false };
const POSITIVE: Rule = Rule::Number { min: 0.0, exclusive: true };

node_parameters! {
    /// Model directory (config.json, model.safetensors, latent_bank.safetensors), relative to the working directory.
    model_path: PathBuf = PathBuf::from("models/default"), Rule::Text;
    /// Grasps generated per input, decoded as one batch.
    num_samples: usize = 16, Rule::Integer { min: 1, max: MAX_NUM_SAMPLES }, live;
    /// Draws per published grasp: num_samples k-medoids representatives of num_samples x oversample draws cover the ways of holding more evenly; 1 publishes the draws.
    oversample: usize = DEFAULT_OVERSAMPLE, Rule::Integer { min: 1, max: MAX_OVERSAMPLE }, live;
    /// Threads that share the decoding and judging of each answer (the decoder thread and decode_threads - 1 workers that spin briefly between answers); the answer is the same, bit for bit, on any number.
    decode_threads: usize = 2, Rule::Integer { min: 1, max: MAX_DECODE_THREADS };
    /// Latents come from an RNG seeded by (seed, input stamp, sample index): the same input always gets the same answer.
    seed: u64 = 0, Rule::Integer { min: 0, max: i64::MAX }, live;
    /// Camera-frame convention of the input and output: opengl (x right, y up, z backwards, HO-3D's) or optical (ROS camera optical frame).
    input_convention: InputConvention = InputConvention::OpenGl, Rule::OneOf(InputConvention::NAMES);
    /// Pairing of object/pose with object/box: 0 pairs exact stamps; > 0 pairs the nearest stamps at most this many seconds apart.
    sync_slop: f64 = 0.0, NON_NEGATIVE, live;
    /// Seconds a message waits for its partner before it is dropped and counted.
    sync_timeout: f64 = 1.0, POSITIVE, live;
    /// An input stamp more than this many seconds before the newest one is a jump back in time (a looped bag, a restarted simulation): messages waiting from the old timeline are dropped.
    time_jump_threshold: f64 = 1.0, POSITIVE, live;
    /// Capacity of each pairing queue and of the decode queue; the oldest is dropped when full.
    queue_size: usize = 64, Rule::Integer { min: 1, max: MAX_QUEUE };
    /// Reliability of every topic (volatile, keep last qos_depth): reliable or best_effort.
    qos_reliability: QosReliability = QosReliability::Reliable, Rule::OneOf(QosReliability::NAMES);
    /// History depth of every topic.
    qos_depth: usize = 10, Rule::Integer { min: 1, max: MAX_QUEUE };
    /// Most samples each output writer keeps, and how many a reliable reader may leave unacknowledged before publishing waits for it.
    output_max_samples: usize = 256, Rule::Integer { min: 1, max: MAX_QUEUE };
    /// MANO shape coefficients copied into every HandGrasp (the model does not generate them).
    mano_betas: [f32; MANO_BETAS_DIM] = [0.0; MANO_BETAS_DIM], Rule::Numbers { len: MANO_BETAS_DIM }, live;
    /// Severity threshold of the log on stderr and /rosout: debug, info, warn or error.
    log_level: LogLevel = LogLevel::Info, Rule::OneOf(LogLevel::NAMES), live;
    /// Largest distance (m) of any box corner from the pose position; a box farther out is rejected.
    max_box_offset: f64 = 0.5, POSITIVE, live;
    /// Seconds between stats lines; 0 turns them off.
    stats_period: f64 = 10.0, NON_NEGATIVE, live;
    /// /diagnostics turns WARN when the p99 latency of a period's answers (input accepted to answer handed to DDS) passes this many seconds.
    diagnostics_max_latency: f64 = 0.1, POSITIVE, live;
    /// Most grasp/markers messages per second of input stamp time (a replay draws the same ones); 0 draws every answer.
    markers_max_rate: f64 = 30.0, NON_NEGATIVE, live;
    /// Publish each object's grasps best first by score; false: in draw order. Without the model's quality calibration the draw order is kept.
    rank: bool = true, Rule::Boolean, live;
    /// Grasps scoring below this are left out (the answer's message says how many); a positive value needs the model's quality calibration.
    min_score: f64 = 0.0, Rule::Range { min: 0.0, max: 1.0, min_exclusive: false }, live;
    /// Publish only grasps whose approach (wrist to palm centre) lies within approach_max_angle of this direction of the output frame, the best of 4 times as many draws; [0, 0, 0]: no constraint.
    approach_direction: [f64; 3] = [0.0; 3], Rule::Numbers { len: 3 }, live;
    /// Half-angle (degrees) of the approach cone round approach_direction.
    approach_max_angle: f64 = 60.0, Rule::Range { min: 0.0, max: 180.0, min_exclusive: true }, live;
    /// Steps of rigid refinement of each grasp against the object's box before it is judged (0: none).
    refine_steps: usize = 0, Rule::Integer { min: 0, max: MAX_REFINE_STEPS }, live;
    /// Widest opening (m) of the parallel-jaw gripper; wider grasps are marked infeasible.
    gripper_max_width: f64 = crate::gripper::DEFAULT_MAX_WIDTH, POSITIVE, live;
    /// Distance (m) from the gripper's parent link (the published pose) to its fingertip centre along the approach.
    gripper_tcp_offset: f64 = crate::gripper::DEFAULT_TCP_OFFSET, NON_NEGATIVE, live;
    /// Distance (m) of the pre-grasp pose back along the approach from the grasp pose.
    pregrasp_distance: f64 = crate::gripper::DEFAULT_PREGRASP_DISTANCE, NON_NEGATIVE, live;
    /// Leave out grasps wider than gripper_max_width instead of publishing them marked infeasible.
    drop_infeasible: bool = false, Rule::Boolean, live;
    /// Largest extent (m) of a detection's box; a larger detection is skipped and counted.
    max_object_size: f64 = 1.0, POSITIVE, live;
    /// Frame every answer is expressed in, through /tf and /tf_static; empty: the input's frame.
    target_frame: String = String::new(), Rule::Text, live;
    /// Seconds of /tf history kept for lookups at an input's stamp.
    tf_buffer_duration: f64 = 10.0, POSITIVE;
    /// Seconds an input waits for its transform to target_frame before it is dropped and counted as no_transform.
    transform_timeout: f64 = 0.1, NON_NEGATIVE, live;
    /// ROS's built-in parameter, accepted so that shared params files work; output stamps are input stamps, so it changes nothing.
    use_sim_time: bool = false, Rule::Boolean;
}

impl NodeParams {
    /// Applies overrides in order over the defaults; an unknown name or a bad value is an error
    /// naming its source.
    pub fn from_overrides(overrides: &[Override]) -> Result<NodeParams, ParamError> {
        let mut p = NodeParams::default();
        for o in overrides {
            match p.set(&o.name, &o.value) {
                Ok(true) => {}
                Ok(false) => {
                    let known = PARAMETERS.iter().map(|s| s.name).collect::<Vec<_>>().join(", ");
                    return Err(ParamError::Unknown {
                        origin: o.source.clone(),
                        name: o.name.clone(),
                        known,
                    });
                }
                Err(value::ValueProblem(problem)) => {
                    return Err(ParamError::BadValue {
                        origin: o.source.clone(),
                        name: o.name.clone(),
                        problem,
                    })
                }
            }
        }
        Ok(p)
    }
}

/// The declaration of `name`.
pub fn spec(name: &str) -> Option<&'static ParamSpec> {
    PARAMETERS.iter().find(|p| p.name == name)
}

/// An enum parameter: its words, in declaration order, and the value of each.
pub trait Choice: Sized + Copy + 'static {
    const NAMES: &'static [&'static str];
    const VALUES: &'static [Self];

    fn name(self) -> &'static str
    where
        Self: PartialEq,
    {
        let at = Self::VALUES.iter().position(|v| *v == self).expect("every value is listed");
        Self::NAMES[at]
    }

    fn from_name(word: &str) -> Option<Self> {
        Self::NAMES.iter().position(|n| *n == word).map(|at| Self::VALUES[at])
    }
}

/// The camera-frame convention of the input (and therefore of the output).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputConvention {
    /// x right, y up, camera looking down -z: HO-3D's frame, the model's own.
    OpenGl,
    /// ROS camera optical frame: x right, y down, z forward.
    Optical,
}

impl Choice for InputConvention {
    const NAMES: &'static [&'static str] = &["opengl", "optical"];
    const VALUES: &'static [Self] = &[Self::OpenGl, Self::Optical];
}

/// DDS reliability of every topic the node creates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QosReliability {
    Reliable,
    BestEffort,
}

impl Choice for QosReliability {
    const NAMES: &'static [&'static str] = &["reliable", "best_effort"];
    const VALUES: &'static [Self] = &[Self::Reliable, Self::BestEffort];
}

/// Severity threshold of the node's log (stderr and /rosout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum LogLevel {
    Debug,
    Info,
    Warn,
    Error,
}

impl Choice for LogLevel {
    const NAMES: &'static [&'static str] = &["debug", "info", "warn", "error"];
    const VALUES: &'static [Self] = &[Self::Debug, Self::Info, Self::Warn, Self::Error];

    /// rcutils' names too, in any case (`WARNING`, `fatal`), as `--log-level` takes them.
    fn from_name(word: &str) -> Option<Self> {
        match word.to_ascii_lowercase().as_str() {
            "debug" => Some(Self::Debug),
            "info" => Some(Self::Info),
            "warn" | "warning" => Some(Self::Warn),
            "error" | "fatal" => Some(Self::Error),
            _ => None,
        }
    }
}

impl LogLevel {
    pub fn tracing_level(self) -> tracing::Level {
        match self {
            Self::Debug => tracing::Level::DEBUG,
            Self::Info => tracing::Level::INFO,
            Self::Warn => tracing::Level::WARN,
            Self::Error => tracing::Level::ERROR,
        }
    }
}

/// The params file of the defaults, with each parameter's description as its comment: what
/// `params/grasp_pose_gen.yaml` holds (a test keeps the two equal).
pub fn params_file_text() -> String {
    let mut out = String::from(
        "# Parameters of the grasp_pose_gen node (ROS 2 params-file format), with their defaults.\n\
         # Written by `grasp_pose_gen params --yaml` from the node's declarations; do not edit by hand.\n\
         # Use: grasp_pose_gen node --ros-args --params-file params/grasp_pose_gen.yaml [-p name:=value ...]\n\
         # The section matches a node named grasp_pose_gen in any namespace.\n\
         /**/grasp_pose_gen:\n  ros__parameters:\n",
    );
    for (spec, (_, value)) in PARAMETERS.iter().zip(NodeParams::default().to_ros_parameters()) {
        out += &format!(
            "    # {} ({})\n    {}: {}\n",
            spec.description,
            spec.rule.accepted(),
            spec.name,
            yaml_value(&value)
        );
    }
    out
}

/// The README's parameter table: name, type, default, accepted values, whether `ros2 param set`
/// changes it while the node runs, description.
pub fn markdown_table() -> String {
    let mut out = String::from(
        "| name | type | default | accepted | live | description |\n|---|---|---|---|---|---|\n",
    );
    for (spec, (_, value)) in PARAMETERS.iter().zip(NodeParams::default().to_ros_parameters()) {
        // a bare `|` would end the cell ("opengl | optical")
        let cell = |text: String| text.replace('|', "\\|");
        out += &format!(
            "| `{}` | {} | `{}` | {} | {} | {} |\n",
            spec.name,
            spec.rule.ros_type(),
            yaml_value(&value),
            cell(spec.rule.accepted()),
            if spec.live { "yes" } else { "no" },
            cell(spec.description.to_string())
        );
    }
    out
}

/// A ROS parameter value as a YAML flow value.
fn yaml_value(v: &ParameterValue) -> String {
    match v {
        ParameterValue::Boolean(b) => b.to_string(),
        ParameterValue::Integer(i) => i.to_string(),
        ParameterValue::Double(d) => format!("{d:?}"),
        // YAML reads nothing at all as null, not as the empty string
        ParameterValue::String(s) if s.is_empty() => "''".into(),
        ParameterValue::String(s) => s.clone(),
        ParameterValue::DoubleArray(a) => {
            format!("[{}]", a.iter().map(|d| format!("{d:?}")).collect::<Vec<_>>().join(", "))
        }
        other => format!("{other:?}"),
    }
}

#[cfg(test)]
mod tests;
