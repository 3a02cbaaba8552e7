//! The decoded value model: what a pickle holds once read, owned and free of shared references.

use super::numpy::{DType, NdArray};

/// A decoded pickle value, owned and free of shared references.
#[derive(Debug, Clone, PartialEq)]
pub enum PyValue {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    /// `bytes`, `bytearray`, and Python 2 `str`.
    Bytes(Vec<u8>),
    Tuple(Vec<PyValue>),
    List(Vec<PyValue>),
    Set(Vec<PyValue>),
    /// Key/value pairs in pickle order.
    Dict(Vec<(PyValue, PyValue)>),
    /// A numpy array; numpy scalars are 0-d arrays.
    Array(NdArray),
    Dtype(DType),
    /// A reference to a class or function that was never called.
    Global {
        module: String,
        name: String,
    },
    /// Something this reader does not decode (an instance of an unknown class, an int wider than
    /// 64 bits, a numpy object array), described in words.
    Opaque(String),
}

impl PyValue {
    /// The value under a string key of a dict; Python 2 keys (bytes) match too.
    pub fn dict_get(&self, key: &str) -> Option<&PyValue> {
        let PyValue::Dict(items) = self else { return None };
        items.iter().find(|(k, _)| k.text_eq(key)).map(|(_, v)| v)
    }

    fn text_eq(&self, key: &str) -> bool {
        match self {
            PyValue::Str(s) => s == key,
            PyValue::Bytes(b) => b == key.as_bytes(),
            _ => false,
        }
    }

    /// The value as text: a `str`, UTF-8 bytes (Python 2's `str`), or a 0-d numpy string.
    pub fn as_text(&self) -> Option<String> {
        match self {
            PyValue::Str(s) => Some(s.clone()),
            PyValue::Bytes(b) => String::from_utf8(b.clone()).ok(),
            PyValue::Array(a) if a.shape.is_empty() => a.text(),
            _ => None,
        }
    }

    /// A short description of the kind of value, for error messages.
    pub fn kind(&self) -> String {
        match self {
            PyValue::None => "None".into(),
            PyValue::Bool(_) => "bool".into(),
            PyValue::Int(_) => "int".into(),
            PyValue::Float(_) => "float".into(),
            PyValue::Str(_) => "str".into(),
            PyValue::Bytes(_) => "bytes".into(),
            PyValue::Tuple(_) => "tuple".into(),
            PyValue::List(_) => "list".into(),
            PyValue::Set(_) => "set".into(),
            PyValue::Dict(_) => "dict".into(),
            PyValue::Array(a) => {
                format!("{} array of shape {}", a.dtype.describe(), python_shape(&a.shape))
            }
            PyValue::Dtype(d) => format!("dtype {}", d.describe()),
            PyValue::Global { module, name } => format!("reference to {module}.{name}"),
            PyValue::Opaque(what) => what.clone(),
        }
    }
}

/// A shape as Python prints it: `(3,)`, `(21, 3)`, `()`.
pub fn python_shape(shape: &[usize]) -> String {
    match shape {
        [] => "()".into(),
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}
