//! Reading one parameter's YAML value by its [`Rule`], and writing it back as a ROS parameter value.

use std::path::PathBuf;

use ros2_client::ParameterValue;
use serde_yaml::Value;

use super::{Choice, InputConvention, LogLevel, QosReliability, Rule};

/// What is wrong with a parameter's value, in words; the caller adds where the value came from and
/// the parameter's name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ValueProblem(pub String);

/// A type a parameter can have.
pub trait ParamValue: Sized {
    fn parse(v: &Value, rule: &Rule) -> Result<Self, ValueProblem>;
    fn to_ros(&self) -> ParameterValue;
}

/// A YAML value as its source text, for messages.
pub fn describe(v: &Value) -> String {
    serde_yaml::to_string(v).map(|s| s.trim().to_string()).unwrap_or_else(|_| format!("{v:?}"))
}

fn integer(v: &Value, rule: &Rule) -> Result<i64, ValueProblem> {
    let n = v
        .as_i64()
        .ok_or_else(|| ValueProblem(format!("expected an integer, got {}", describe(v))))?;
    match rule {
        Rule::Integer { min, max } if n < *min || n > *max => {
            Err(ValueProblem(format!("expected an integer from {min} to {max}, got {n}")))
        }
        _ => Ok(n),
    }
}

/// A finite number; integers are accepted too (`sync_slop: 0`), as nobody means anything else.
fn number(v: &Value) -> Result<f64, ValueProblem> {
    let x = v
        .as_f64()
        .ok_or_else(|| ValueProblem(format!("expected a number, got {}", describe(v))))?;
    if !x.is_finite() {
        return Err(ValueProblem(format!("expected a finite number, got {x}")));
    }
    Ok(x)
}

fn text(v: &Value) -> Result<String, ValueProblem> {
    match v {
        Value::String(s) => Ok(s.clone()),
        other => Err(ValueProblem(format!("expected a string, got {}", describe(other)))),
    }
}

impl ParamValue for usize {
    fn parse(v: &Value, rule: &Rule) -> Result<Self, ValueProblem> {
        integer(v, rule).map(|n| n as usize)
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::Integer(*self as i64)
    }
}

impl ParamValue for u64 {
    fn parse(v: &Value, rule: &Rule) -> Result<Self, ValueProblem> {
        integer(v, rule).map(|n| n as u64)
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::Integer(*self as i64)
    }
}

impl ParamValue for f64 {
    fn parse(v: &Value, rule: &Rule) -> Result<Self, ValueProblem> {
        let x = number(v)?;
        match rule {
            Rule::Number { min, exclusive: false } if x < *min => {
                Err(ValueProblem(format!("expected a number >= {min}, got {x}")))
            }
            Rule::Number { min, exclusive: true } if x <= *min => {
                Err(ValueProblem(format!("expected a number > {min}, got {x}")))
            }
            Rule::Range { min, max, min_exclusive }
                if x > *max || x < *min || (*min_exclusive && x == *min) =>
            {
                Err(ValueProblem(format!("expected a number {}, got {x}", rule.accepted())))
            }
            _ => Ok(x),
        }
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::Double(*self)
    }
}

impl ParamValue for bool {
    fn parse(v: &Value, _: &Rule) -> Result<Self, ValueProblem> {
        v.as_bool()
            .ok_or_else(|| ValueProblem(format!("expected true or false, got {}", describe(v))))
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::Boolean(*self)
    }
}

impl ParamValue for String {
    fn parse(v: &Value, _: &Rule) -> Result<Self, ValueProblem> {
        text(v)
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::String(self.clone())
    }
}

impl ParamValue for PathBuf {
    fn parse(v: &Value, _: &Rule) -> Result<Self, ValueProblem> {
        text(v).map(PathBuf::from)
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::String(self.display().to_string())
    }
}

/// A list of exactly `N` finite numbers.
fn numbers<const N: usize>(v: &Value) -> Result<[f64; N], ValueProblem> {
    let Value::Sequence(items) = v else {
        return Err(ValueProblem(format!("expected a list of {N} numbers, got {}", describe(v))));
    };
    if items.len() != N {
        return Err(ValueProblem(format!("expected {N} numbers, got {}", items.len())));
    }
    let mut out = [0f64; N];
    for (k, (slot, item)) in out.iter_mut().zip(items).enumerate() {
        *slot = number(item).map_err(|e| ValueProblem(format!("element {k}: {e}")))?;
    }
    Ok(out)
}

impl<const N: usize> ParamValue for [f64; N] {
    fn parse(v: &Value, _: &Rule) -> Result<Self, ValueProblem> {
        numbers(v)
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::DoubleArray(self.to_vec())
    }
}

impl<const N: usize> ParamValue for [f32; N] {
    fn parse(v: &Value, _: &Rule) -> Result<Self, ValueProblem> {
        numbers::<N>(v).map(|a| a.map(|x| x as f32))
    }
    fn to_ros(&self) -> ParameterValue {
        ParameterValue::DoubleArray(self.iter().map(|b| *b as f64).collect())
    }
}

/// Enum parameters read their word with `Choice::from_name`.
macro_rules! choice_value {
    ($($t:ty),*) => {$(
        impl ParamValue for $t {
            fn parse(v: &Value, _: &Rule) -> Result<Self, ValueProblem> {
                let word = text(v)?;
                <$t as Choice>::from_name(&word).ok_or_else(|| ValueProblem(format!("expected {}, got {word:?}", <$t as Choice>::NAMES.join(" or "))))
            }
            fn to_ros(&self) -> ParameterValue {
                ParameterValue::String(self.name().into())
            }
        }
    )*};
}

choice_value!(InputConvention, QosReliability, LogLevel);
