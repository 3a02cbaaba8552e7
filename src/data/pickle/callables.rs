//! What REDUCE, NEWOBJ and BUILD make: the few callables that build data, recognised by name
//! (numpy's `_reconstruct`, `_frombuffer`, `scalar` and `dtype`, `_codecs.encode`, `bytearray`,
//! `set`, `OrderedDict`), and opaque objects for every other global. Nothing is executed.
//!
//! Every copy made from an argument, and every text argument read, is charged to the decoding's
//! [`Budget`]: the arguments may be memo entries fetched again and again.

use std::cell::RefCell;
use std::rc::Rc;

use super::budget::{Budget, Expands};
use super::machine::Val;
use super::numpy::{ByteOrder, DType, NdArray, NumpyError};

/// Objects built by calling a global.
#[derive(Debug)]
pub(super) enum Obj {
    Dtype(DType),
    /// The empty array `_reconstruct` returns; BUILD fills it.
    PendingArray,
    Array(NdArray),
    Opaque(String),
}

/// Arguments a recognised callable cannot use, or state BUILD cannot apply.
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    #[error("arguments of {module}.{name} are a {kind}, not a tuple")]
    ArgumentsNotATuple { module: String, name: String, kind: &'static str },
    #[error("numpy.dtype needs a type code")]
    NoTypeCode,
    #[error("_codecs.encode needs a str")]
    EncodeNeedsText,
    #[error("text encoding {0:?} is not supported")]
    UnknownEncoding(String),
    #[error("character U+{0:04X} is not latin-1")]
    NotLatin1(u32),
    #[error("byte value {0} is out of range")]
    ByteOutOfRange(i64),
    #[error("byte value is a {0}")]
    ByteNotAnInt(&'static str),
    #[error("unrecognised arguments to bytearray")]
    BytearrayArguments,
    #[error("{what} is not a numpy dtype")]
    NotADtype { what: &'static str },
    #[error("{what} is a {kind}, not bytes")]
    NotBytes { what: &'static str, kind: &'static str },
    #[error("{what} is missing")]
    Missing { what: &'static str },
    #[error("array shape is not a tuple")]
    ShapeNotATuple,
    #[error("array dimension {0} is negative")]
    NegativeDimension(i64),
    #[error("array dimension is a {0}")]
    DimensionNotAnInt(&'static str),
    #[error("array order {0:?} is neither C nor F")]
    UnknownOrder(String),
    #[error("array order flag is a {0}")]
    OrderFlagNotABool(&'static str),
    #[error("cannot apply state to a {0}")]
    NoStateToApply(&'static str),
    #[error("array state given twice")]
    StateGivenTwice,
    #[error("array state is not a tuple")]
    ArrayStateNotATuple,
    #[error("array state has {0} items, expected 4 or 5")]
    ArrayStateLength(usize),
    #[error("dtype state is not a tuple")]
    DtypeStateNotATuple,
    #[error(transparent)]
    Numpy(#[from] NumpyError),
    #[error(transparent)]
    Expands(#[from] Expands),
}

pub(super) fn new_obj(obj: Obj) -> Val {
    Val::Obj(Rc::new(RefCell::new(obj)))
}

/// NEWOBJ and NEWOBJ_EX: an instance of a class this reader does not build.
pub(super) fn opaque_instance(class: &Val, budget: &mut Budget) -> Result<Val, Expands> {
    let what = match class {
        Val::Global(g) => {
            budget.bytes(g.0.len() + g.1.len())?;
            format!("instance of {}.{}", g.0, g.1)
        }
        other => format!("instance of a {}", other.kind()),
    };
    Ok(new_obj(Obj::Opaque(what)))
}

fn is_numpy_module(module: &str, sub: &str) -> bool {
    let sub_of = |root: &str| {
        module
            .strip_prefix(root)
            .is_some_and(|rest| rest == sub || rest == format!("{sub}_umath").as_str())
    };
    sub_of("numpy.core.") || sub_of("numpy._core.")
}

/// REDUCE: the callables that build data, recognised by name; anything else is opaque.
pub(super) fn call(callable: &Val, args: &Val, budget: &mut Budget) -> Result<Val, CallError> {
    let Val::Global(g) = callable else {
        return Ok(new_obj(Obj::Opaque(format!("result of calling a {}", callable.kind()))));
    };
    let (module, name) = (g.0.as_str(), g.1.as_str());
    let args: &[Val] = match args {
        Val::Tuple(t) => t,
        Val::None => &[],
        other => {
            return Err(CallError::ArgumentsNotATuple {
                module: module.into(),
                name: name.into(),
                kind: other.kind(),
            })
        }
    };
    let numpy_multiarray =
        is_numpy_module(module, "multiarray") || module == "numpy.core._multiarray_umath";
    let builtins = module == "builtins" || module == "__builtin__";
    match name {
        "_reconstruct" if numpy_multiarray => Ok(new_obj(Obj::PendingArray)),
        "scalar" if numpy_multiarray => numpy_scalar(args, budget),
        "_frombuffer" if is_numpy_module(module, "numeric") => numpy_frombuffer(args, budget),
        "dtype" if module == "numpy" || module.starts_with("numpy.") => {
            let code = text_arg(args.first(), budget)?.ok_or(CallError::NoTypeCode)?;
            Ok(new_obj(Obj::Dtype(DType::parse(code)?)))
        }
        "encode" if module == "_codecs" => codecs_encode(args, budget),
        "bytearray" | "bytes" if builtins => builtin_bytes(args, budget),
        // the set shares the list's items rather than copying them: a memo entry passed again
        // and again then costs nothing, and nothing changes the list afterwards in a real pickle
        "set" | "frozenset" if builtins => Ok(match args.first() {
            Some(Val::List(l)) => Val::Set(Rc::clone(l)),
            _ => Val::Set(Rc::default()),
        }),
        "OrderedDict" if module == "collections" => Ok(Val::Dict(Rc::default())),
        _ => {
            budget.bytes(module.len() + name.len())?;
            Ok(new_obj(Obj::Opaque(format!("instance of {module}.{name}"))))
        }
    }
}

/// An argument's text, charged to the budget for the walk over it.
fn text_arg<'v>(v: Option<&'v Val>, budget: &mut Budget) -> Result<Option<&'v str>, Expands> {
    let text = v.and_then(Val::text);
    budget.bytes(text.map_or(0, str::len))?;
    Ok(text)
}

/// `_codecs.encode(text, 'latin1')`: how Python 3 writes bytes at protocol 2 (code points are bytes).
fn codecs_encode(args: &[Val], budget: &mut Budget) -> Result<Val, CallError> {
    let Some(Val::Str(text)) = args.first() else { return Err(CallError::EncodeNeedsText) };
    let encoding = text_arg(args.get(1), budget)?.unwrap_or("utf-8");
    Ok(Val::Bytes(Rc::new(encode_text(text, encoding, budget)?)))
}

fn encode_text(text: &str, encoding: &str, budget: &mut Budget) -> Result<Vec<u8>, CallError> {
    budget.bytes(text.len())?;
    match encoding.to_ascii_lowercase().replace('_', "-").as_str() {
        "latin1" | "latin-1" | "iso-8859-1" | "iso8859-1" => latin1_bytes(text),
        "utf-8" | "utf8" => Ok(text.as_bytes().to_vec()),
        other => Err(CallError::UnknownEncoding(other.to_string())),
    }
}

/// The code points of a text below 256 as bytes. Protocol 2 sends all array data this way, so this
/// works on the UTF-8 directly: code points 0x80..=0xFF are the two-byte sequences C2/C3 xx.
pub(super) fn latin1_bytes(text: &str) -> Result<Vec<u8>, CallError> {
    let utf8 = text.as_bytes();
    let mut out = Vec::with_capacity(utf8.len());
    let mut i = 0;
    while i < utf8.len() {
        match utf8[i] {
            b @ 0..=0x7f => out.push(b),
            lead @ (0xc2 | 0xc3) => {
                i += 1;
                out.push(((lead & 0x03) << 6) | (utf8[i] & 0x3f));
            }
            _ => {
                let c = text[i..].chars().next().expect("i is at a character boundary");
                return Err(CallError::NotLatin1(c as u32));
            }
        }
        i += 1;
    }
    Ok(out)
}

/// `bytearray(...)` / `bytes(...)` as written below protocol 5.
fn builtin_bytes(args: &[Val], budget: &mut Budget) -> Result<Val, CallError> {
    let bytes = match args {
        [] => Vec::new(),
        [Val::Bytes(b)] => {
            budget.bytes(b.len())?;
            b.to_vec()
        }
        [Val::Str(s), enc] => {
            encode_text(s, text_arg(Some(enc), budget)?.unwrap_or("utf-8"), budget)?
        }
        [Val::List(l)] => {
            let items = l.borrow();
            budget.bytes(items.len())?;
            items
                .iter()
                .map(|v| match v {
                    Val::Int(i) => u8::try_from(*i).map_err(|_| CallError::ByteOutOfRange(*i)),
                    other => Err(CallError::ByteNotAnInt(other.kind())),
                })
                .collect::<Result<_, _>>()?
        }
        _ => return Err(CallError::BytearrayArguments),
    };
    Ok(Val::Bytes(Rc::new(bytes)))
}

/// The dtype object an argument refers to, with its BUILD state applied.
fn dtype_arg(v: Option<&Val>, what: &'static str) -> Result<DType, CallError> {
    if let Some(Val::Obj(o)) = v {
        if let Obj::Dtype(d) = &*o.borrow() {
            return Ok(d.clone());
        }
    }
    Err(CallError::NotADtype { what })
}

/// Bytes of array data: bytes, or (protocol 2 without `_codecs`) a latin-1 str.
fn data_arg(
    v: Option<&Val>,
    what: &'static str,
    budget: &mut Budget,
) -> Result<Vec<u8>, CallError> {
    match v {
        Some(Val::Bytes(b)) => {
            budget.bytes(b.len())?;
            Ok(b.to_vec())
        }
        Some(Val::Str(s)) => encode_text(s, "latin1", budget),
        Some(other) => Err(CallError::NotBytes { what, kind: other.kind() }),
        None => Err(CallError::Missing { what }),
    }
}

fn shape_arg(v: Option<&Val>, budget: &mut Budget) -> Result<Vec<usize>, CallError> {
    let dimension = |d: &Val| match d {
        Val::Int(n) => usize::try_from(*n).map_err(|_| CallError::NegativeDimension(*n)),
        other => Err(CallError::DimensionNotAnInt(other.kind())),
    };
    let mut charged = |n: usize| budget.bytes(n * std::mem::size_of::<usize>());
    match v {
        Some(Val::Tuple(t)) => {
            charged(t.len())?;
            t.iter().map(dimension).collect()
        }
        Some(Val::List(l)) => {
            let items = l.borrow();
            charged(items.len())?;
            items.iter().map(dimension).collect()
        }
        Some(d @ Val::Int(_)) => Ok(vec![dimension(d)?]),
        _ => Err(CallError::ShapeNotATuple),
    }
}

/// `numpy.core.multiarray.scalar(dtype, data)`: a numpy scalar, kept as a 0-d array.
fn numpy_scalar(args: &[Val], budget: &mut Budget) -> Result<Val, CallError> {
    let dtype = dtype_arg(args.first(), "scalar dtype")?;
    if dtype.kind == 'O' {
        return Ok(new_obj(Obj::Opaque("numpy object scalar".into())));
    }
    let data = data_arg(args.get(1), "scalar data", budget)?;
    Ok(new_obj(Obj::Array(NdArray::new(Vec::new(), dtype, false, data)?)))
}

/// `numpy.core.numeric._frombuffer(buffer, dtype, shape, order)`: protocol 5's arrays.
fn numpy_frombuffer(args: &[Val], budget: &mut Budget) -> Result<Val, CallError> {
    let data = data_arg(args.first(), "array buffer", budget)?;
    let dtype = dtype_arg(args.get(1), "array dtype")?;
    let shape = shape_arg(args.get(2), budget)?;
    let fortran = match text_arg(args.get(3), budget)? {
        Some("F") => true,
        Some("C") | None => false,
        Some(other) => return Err(CallError::UnknownOrder(other.to_string())),
    };
    Ok(new_obj(Obj::Array(NdArray::new(shape, dtype, fortran, data)?)))
}

/// BUILD: fills numpy arrays and dtypes from their state; other objects ignore it.
pub(super) fn build(target: &Val, state: &Val, budget: &mut Budget) -> Result<(), CallError> {
    let Val::Obj(o) = target else {
        return match target {
            Val::Dict(_) | Val::List(_) | Val::Set(_) => Ok(()), // slot state of a container subclass
            other => Err(CallError::NoStateToApply(other.kind())),
        };
    };
    // the state may hold the object itself: it is read with no borrow of the object held
    match &mut *o.borrow_mut() {
        Obj::Dtype(d) => return set_dtype_state(d, state, budget), // reads only text and ints
        Obj::PendingArray => {}
        Obj::Array(_) => return Err(CallError::StateGivenTwice),
        Obj::Opaque(_) => return Ok(()),
    }
    let array = array_from_state(state, budget)?;
    *o.borrow_mut() = array;
    Ok(())
}

/// Applies the state tuple of `dtype.__setstate__`:
/// `(version, byteorder, subarray, names, fields, elsize, alignment, flags[, metadata])`.
fn set_dtype_state(d: &mut DType, state: &Val, budget: &mut Budget) -> Result<(), CallError> {
    let Val::Tuple(items) = state else { return Err(CallError::DtypeStateNotATuple) };
    if let Some(code) = text_arg(items.get(1), budget)? {
        d.byte_order = ByteOrder::from_code(code)?;
    }
    let present = |i: usize| items.get(i).is_some_and(|v| !matches!(v, Val::None));
    if present(2) || present(3) {
        d.structured = true;
    }
    if let Some(Val::Int(elsize)) = items.get(5) {
        if *elsize > 0 && matches!(d.kind, 'U' | 'S' | 'V') {
            d.itemsize = *elsize as usize;
        }
    }
    Ok(())
}

/// `ndarray.__setstate__`: `(version, shape, dtype, is_fortran, data)`, or the 4-tuple without
/// the version that old numpy wrote.
fn array_from_state(state: &Val, budget: &mut Budget) -> Result<Obj, CallError> {
    let Val::Tuple(items) = state else { return Err(CallError::ArrayStateNotATuple) };
    let items: &[Val] = match items.len() {
        5 => &items[1..],
        4 => items,
        n => return Err(CallError::ArrayStateLength(n)),
    };
    let shape = shape_arg(items.first(), budget)?;
    let dtype = dtype_arg(items.get(1), "array dtype")?;
    let fortran = match &items[2] {
        Val::Bool(b) => *b,
        Val::Int(i) => *i != 0,
        other => return Err(CallError::OrderFlagNotABool(other.kind())),
    };
    if dtype.kind == 'O' || matches!(items[3], Val::List(_)) {
        return Ok(Obj::Opaque("numpy object array".into()));
    }
    let data = data_arg(items.get(3), "array data", budget)?;
    Ok(Obj::Array(NdArray::new(shape, dtype, fortran, data)?))
}
