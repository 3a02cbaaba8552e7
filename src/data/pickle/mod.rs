//! A Python pickle reader for the files HO-3D ships: dicts of numpy arrays, strings, numbers and None.
//!
//! It is a small pickle virtual machine written against the opcode table of CPython's `pickletools`,
//! for the opcode subset that numpy arrays and plain containers use in protocols 1 to 5, including
//! pickles written by Python 2 (their `str`, dict keys and array data alike, arrives as
//! SHORT_BINSTRING/BINSTRING and is read as bytes). Protocol-0 text pickles and out-of-band buffers
//! are refused with an error naming the opcode and its byte offset.
//!
//! Nothing is executed: a global is only a name. The few callables that build data are recognised by
//! name (numpy's `_reconstruct`, `_frombuffer`, `scalar` and `dtype`, `_codecs.encode`, `bytearray`,
//! `set`, `OrderedDict`); any other global produces an [`PyValue::Opaque`] value, so one unknown
//! object does not stop the reading of the other keys of a dict.
//!
//! Hostile input is bounded: the whole file is read first, every length is checked against the bytes
//! that remain before anything is allocated, array data must match its shape exactly, and the memo
//! is a map, so a bogus index allocates nothing.
//!
//! See `shared/notes/numpy-in-pickles.md` for what each protocol writes for an array.

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::Path;
#[cfg(test)]
use std::path::PathBuf;
use std::rc::Rc;

/// An error reading one pickle file; the message names the file and, for format errors, the byte.
#[derive(Debug, thiserror::Error)]
pub enum PickleError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}: {reason}")]
    Format { file: String, reason: String },
}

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
    Global { module: String, name: String },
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
            PyValue::Array(a) => format!("{} array of shape {}", a.dtype.describe(), python_shape(&a.shape)),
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

/// Byte order of a numpy dtype.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    Little,
    Big,
    /// `|`: single bytes, strings and objects.
    NotApplicable,
}

impl ByteOrder {
    const NATIVE: ByteOrder = if cfg!(target_endian = "big") { ByteOrder::Big } else { ByteOrder::Little };

    fn from_code(code: &str) -> Option<ByteOrder> {
        match code {
            "<" => Some(ByteOrder::Little),
            ">" => Some(ByteOrder::Big),
            "|" => Some(ByteOrder::NotApplicable),
            "=" | "" => Some(ByteOrder::NATIVE),
            _ => None,
        }
    }
}

/// A numpy dtype as far as this reader needs it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DType {
    /// numpy's kind character: `f` float, `i` signed, `u` unsigned, `b` bool, `U` unicode, `S`
    /// bytes, `O` object, `V` void/structured, ...
    pub kind: char,
    pub itemsize: usize,
    pub byte_order: ByteOrder,
    /// Has fields or a sub-array: not a plain scalar type.
    pub structured: bool,
}

impl DType {
    /// Parses numpy's dtype constructor argument (`'f8'`, `'<i4'`, `'U15'`, `'b1'`, `'O8'`).
    fn parse(code: &str) -> Result<DType, String> {
        let (order, rest) = match code.chars().next() {
            Some(c @ ('<' | '>' | '|' | '=')) => (ByteOrder::from_code(&c.to_string()), &code[1..]),
            _ => (None, code),
        };
        let mut chars = rest.chars();
        let kind = chars.next().ok_or_else(|| format!("empty dtype code {code:?}"))?;
        let digits = chars.as_str();
        let count: usize = if digits.is_empty() {
            0
        } else {
            digits.parse().map_err(|_| format!("dtype code {code:?} is not a kind and a size"))?
        };
        let itemsize = if kind == 'U' { count.saturating_mul(4) } else { count };
        let default_order = if itemsize <= 1 || matches!(kind, 'U' | 'S' | 'O' | 'V') {
            ByteOrder::NotApplicable
        } else {
            ByteOrder::NATIVE
        };
        Ok(DType { kind, itemsize, byte_order: order.unwrap_or(default_order), structured: false })
    }

    /// numpy's `dtype.str` spelling: `<f8`, `|b1`, `<U15`.
    pub fn describe(&self) -> String {
        let order = match self.byte_order {
            ByteOrder::Little => '<',
            ByteOrder::Big => '>',
            ByteOrder::NotApplicable => '|',
        };
        let size = if self.kind == 'U' { self.itemsize / 4 } else { self.itemsize };
        let structured = if self.structured { " (structured)" } else { "" };
        format!("{order}{}{size}{structured}", self.kind)
    }

    pub fn is_float(&self) -> bool {
        self.kind == 'f' && !self.structured && matches!(self.itemsize, 2 | 4 | 8)
    }

    /// Applies the state tuple of `dtype.__setstate__`:
    /// `(version, byteorder, subarray, names, fields, elsize, alignment, flags[, metadata])`.
    fn set_state(&mut self, state: &Val) -> Result<(), String> {
        let Val::Tuple(items) = state else { return Err("dtype state is not a tuple".into()) };
        if let Some(code) = items.get(1).and_then(Val::text) {
            self.byte_order = ByteOrder::from_code(&code).ok_or_else(|| format!("unknown byte order {code:?}"))?;
        }
        let present = |i: usize| items.get(i).is_some_and(|v| !matches!(v, Val::None));
        if present(2) || present(3) {
            self.structured = true;
        }
        if let Some(Val::Int(elsize)) = items.get(5) {
            if *elsize > 0 && matches!(self.kind, 'U' | 'S' | 'V') {
                self.itemsize = *elsize as usize;
            }
        }
        Ok(())
    }
}

/// A numpy array: raw element bytes in memory order (C or Fortran), with shape and dtype.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub shape: Vec<usize>,
    pub dtype: DType,
    pub fortran_order: bool,
    data: Vec<u8>,
}

impl NdArray {
    /// Checks that the data fills the shape exactly, so that no later access can run out of bounds.
    fn new(shape: Vec<usize>, dtype: DType, fortran_order: bool, data: Vec<u8>) -> Result<NdArray, String> {
        let count = shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
        let needed = count.and_then(|c| c.checked_mul(dtype.itemsize));
        if needed != Some(data.len()) {
            return Err(format!(
                "array data holds {} bytes, but shape {} of {} needs {}",
                data.len(),
                python_shape(&shape),
                dtype.describe(),
                needed.map_or("more than fits in memory".into(), |n| n.to_string())
            ));
        }
        Ok(NdArray { shape, dtype, fortran_order, data })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The values as float32 in C (row-major) order; float16, float32 and float64 are accepted.
    pub fn to_f32(&self) -> Result<Vec<f32>, String> {
        Ok(self.to_f64()?.into_iter().map(|v| v as f32).collect())
    }

    /// The values as float64 in C order; float16, float32 and float64 are accepted.
    pub fn to_f64(&self) -> Result<Vec<f64>, String> {
        if !self.dtype.is_float() {
            return Err(format!("dtype {} is not a float type", self.dtype.describe()));
        }
        Ok(self.c_order_elements().map(|e| self.float_at(e)).collect())
    }

    /// The values as i64 in C order; signed, unsigned and bool arrays of up to 8 bytes are accepted.
    pub fn to_i64(&self) -> Result<Vec<i64>, String> {
        let d = &self.dtype;
        let integer = !d.structured && matches!((d.kind, d.itemsize), ('i' | 'u', 1 | 2 | 4 | 8) | ('b', 1));
        if !integer {
            return Err(format!("dtype {} is not an integer type", d.describe()));
        }
        self.c_order_elements().map(|e| self.int_at(e)).collect()
    }

    /// The text of a 0-d numpy string (`numpy.str_` or `numpy.bytes_`), trailing NULs removed.
    pub fn text(&self) -> Option<String> {
        if !self.shape.is_empty() || self.dtype.structured {
            return None;
        }
        match self.dtype.kind {
            'U' => {
                let big = self.dtype.byte_order == ByteOrder::Big;
                let chars: Option<String> = self
                    .data
                    .chunks_exact(4)
                    .map(|c| {
                        let b = [c[0], c[1], c[2], c[3]];
                        char::from_u32(if big { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) })
                    })
                    .collect();
                chars.map(|s| s.trim_end_matches('\0').to_string())
            }
            'S' => String::from_utf8(self.data.clone()).ok().map(|s| s.trim_end_matches('\0').to_string()),
            _ => None,
        }
    }

    /// Element indices into the stored data, visited in C order whatever the storage order.
    fn c_order_elements(&self) -> Box<dyn Iterator<Item = usize> + '_> {
        let n = self.len();
        if !self.fortran_order || self.shape.len() < 2 {
            return Box::new(0..n);
        }
        // Fortran strides: the first axis varies fastest.
        let mut strides = vec![1usize; self.shape.len()];
        for k in 1..self.shape.len() {
            strides[k] = strides[k - 1] * self.shape[k - 1];
        }
        Box::new((0..n).map(move |c_index| {
            let mut rest = c_index;
            let mut f_index = 0;
            for k in (0..self.shape.len()).rev() {
                f_index += (rest % self.shape[k]) * strides[k];
                rest /= self.shape[k];
            }
            f_index
        }))
    }

    fn element(&self, e: usize) -> &[u8] {
        let size = self.dtype.itemsize;
        &self.data[e * size..(e + 1) * size]
    }

    /// The element's bytes in little-endian order.
    fn element_le<const N: usize>(&self, e: usize) -> [u8; N] {
        let mut b: [u8; N] = self.element(e).try_into().expect("element size checked by the caller");
        if self.dtype.byte_order == ByteOrder::Big {
            b.reverse();
        }
        b
    }

    fn float_at(&self, e: usize) -> f64 {
        match self.dtype.itemsize {
            2 => half::f16::from_le_bytes(self.element_le::<2>(e)).to_f64(),
            4 => f32::from_le_bytes(self.element_le::<4>(e)) as f64,
            _ => f64::from_le_bytes(self.element_le::<8>(e)),
        }
    }

    fn int_at(&self, e: usize) -> Result<i64, String> {
        let signed = self.dtype.kind == 'i';
        Ok(match (self.dtype.itemsize, signed) {
            (1, true) => self.element(e)[0] as i8 as i64,
            (1, false) => self.element(e)[0] as i64,
            (2, true) => i16::from_le_bytes(self.element_le::<2>(e)) as i64,
            (2, false) => u16::from_le_bytes(self.element_le::<2>(e)) as i64,
            (4, true) => i32::from_le_bytes(self.element_le::<4>(e)) as i64,
            (4, false) => u32::from_le_bytes(self.element_le::<4>(e)) as i64,
            (_, true) => i64::from_le_bytes(self.element_le::<8>(e)),
            (_, false) => {
                let v = u64::from_le_bytes(self.element_le::<8>(e));
                i64::try_from(v).map_err(|_| format!("value {v} does not fit in i64"))?
            }
        })
    }
}

/// Reads and decodes one pickle file.
pub fn load_file(path: &Path) -> Result<PyValue, PickleError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| PickleError::Io { file: file.clone(), source })?;
    parse(&bytes).map_err(|reason| PickleError::Format { file, reason })
}

/// Decodes a pickle held in memory. The error names the byte offset of the failing opcode.
pub fn parse(bytes: &[u8]) -> Result<PyValue, String> {
    check_looks_like_a_pickle(bytes)?;
    let mut vm = Machine { input: bytes, pos: 0, stack: Vec::new(), marks: Vec::new(), memo: HashMap::new() };
    let top = vm.run()?;
    Copier::for_input(bytes.len()).copy(&top, 0)
}

/// Refuses files that cannot be a pickle before the machine makes a confusing error out of them.
fn check_looks_like_a_pickle(bytes: &[u8]) -> Result<(), String> {
    const PROTOCOL_1_OPENERS: &[u8] = b"}]()cN";
    match bytes.first() {
        None => Err("not a pickle: the file is empty".into()),
        Some(0x80) => Ok(()),
        Some(b) if PROTOCOL_1_OPENERS.contains(b) => Ok(()),
        Some(_) => {
            let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
            Err(format!("not a pickle: it starts with bytes {}, not the protocol header 80", head.join(" ")))
        }
    }
}

/// Values on the machine's stack. Containers and objects are shared (`Rc`), because the memo and
/// later opcodes (APPENDS, SETITEMS, BUILD) must see and change the same object.
#[derive(Debug, Clone)]
enum Val {
    None,
    Bool(bool),
    Int(i64),
    /// An int wider than 64 bits: only its width is kept.
    BigInt(usize),
    Float(f64),
    Str(Rc<str>),
    Bytes(Rc<Vec<u8>>),
    Tuple(Rc<Vec<Val>>),
    List(Rc<RefCell<Vec<Val>>>),
    Set(Rc<RefCell<Vec<Val>>>),
    Dict(Rc<RefCell<Vec<(Val, Val)>>>),
    Global(Rc<(String, String)>),
    Obj(Rc<RefCell<Obj>>),
}

/// Objects built by calling a global.
#[derive(Debug)]
enum Obj {
    Dtype(DType),
    /// The empty array `_reconstruct` returns; BUILD fills it.
    PendingArray,
    Array(NdArray),
    Opaque(String),
}

impl Val {
    fn text(&self) -> Option<String> {
        match self {
            Val::Str(s) => Some(s.to_string()),
            Val::Bytes(b) => String::from_utf8(b.to_vec()).ok(),
            _ => None,
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            Val::None => "None",
            Val::Bool(_) => "bool",
            Val::Int(_) | Val::BigInt(_) => "int",
            Val::Float(_) => "float",
            Val::Str(_) => "str",
            Val::Bytes(_) => "bytes",
            Val::Tuple(_) => "tuple",
            Val::List(_) => "list",
            Val::Set(_) => "set",
            Val::Dict(_) => "dict",
            Val::Global(_) => "global",
            Val::Obj(_) => "object",
        }
    }
}

struct Machine<'a> {
    input: &'a [u8],
    pos: usize,
    stack: Vec<Val>,
    /// Stack lengths at each MARK.
    marks: Vec<usize>,
    memo: HashMap<u32, Val>,
}

/// Deepest nesting turned into a [`PyValue`]; deeper (or self-referencing) data is refused.
const MAX_DEPTH: usize = 100;

impl<'a> Machine<'a> {
    fn run(&mut self) -> Result<Val, String> {
        loop {
            let at = self.pos;
            let Some(&op) = self.input.get(at) else {
                return Err(format!("truncated: the file ends at byte {at} before the STOP opcode"));
            };
            self.pos += 1;
            let name = opcode_name(op).ok_or_else(|| format!("byte {at}: 0x{op:02x} is not a pickle opcode"))?;
            let done = self.step(op).map_err(|e| format!("byte {at}: {name}: {e}"))?;
            if done {
                return self.pop().map_err(|e| format!("byte {at}: STOP: {e}"));
            }
        }
    }

    /// Executes one opcode; true at STOP.
    fn step(&mut self, op: u8) -> Result<bool, String> {
        match op {
            b'.' => return Ok(true),
            0x80 => {
                let version = self.take(1, "its protocol version")?[0];
                if version > 5 {
                    return Err(format!("protocol {version} is newer than this reader knows (5)"));
                }
            }
            0x95 => {
                self.take(8, "its frame length")?; // framing is only a read-ahead hint
            }
            b'N' => self.stack.push(Val::None),
            0x88 => self.stack.push(Val::Bool(true)),
            0x89 => self.stack.push(Val::Bool(false)),
            b'J' => {
                let v = i32::from_le_bytes(self.array::<4>("its int")?);
                self.stack.push(Val::Int(v as i64));
            }
            b'K' => {
                let v = self.take(1, "its int")?[0];
                self.stack.push(Val::Int(v as i64));
            }
            b'M' => {
                let v = u16::from_le_bytes(self.array::<2>("its int")?);
                self.stack.push(Val::Int(v as i64));
            }
            0x8a => {
                let n = self.take(1, "its length")?[0] as usize;
                let v = long_from_le(self.take(n, "its int")?);
                self.stack.push(v);
            }
            0x8b => {
                let n = self.length_i32("its length")?;
                let v = long_from_le(self.take(n, "its int")?);
                self.stack.push(v);
            }
            b'I' => {
                let line = self.line("its int")?;
                self.stack.push(text_int(&line, false)?);
            }
            b'L' => {
                let line = self.line("its int")?;
                self.stack.push(text_int(&line, true)?);
            }
            b'G' => {
                let v = f64::from_be_bytes(self.array::<8>("its float")?);
                self.stack.push(Val::Float(v));
            }
            b'X' => {
                let n = u32::from_le_bytes(self.array::<4>("its length")?) as u64;
                self.push_str(n)?;
            }
            0x8c => {
                let n = self.take(1, "its length")?[0] as u64;
                self.push_str(n)?;
            }
            0x8d => {
                let n = u64::from_le_bytes(self.array::<8>("its length")?);
                self.push_str(n)?;
            }
            b'C' | b'U' => {
                let n = self.take(1, "its length")?[0] as u64;
                self.push_bytes(n)?;
            }
            b'B' => {
                let n = u32::from_le_bytes(self.array::<4>("its length")?) as u64;
                self.push_bytes(n)?;
            }
            b'T' => {
                let n = self.length_i32("its length")? as u64;
                self.push_bytes(n)?;
            }
            0x8e | 0x96 => {
                let n = u64::from_le_bytes(self.array::<8>("its length")?);
                self.push_bytes(n)?;
            }
            b'}' => self.stack.push(Val::Dict(Rc::default())),
            b']' => self.stack.push(Val::List(Rc::default())),
            b')' => self.stack.push(Val::Tuple(Rc::default())),
            0x8f => self.stack.push(Val::Set(Rc::default())),
            b'(' => self.marks.push(self.stack.len()),
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                let items = self.pop_n(n)?;
                self.stack.push(Val::Tuple(Rc::new(items)));
            }
            b't' => {
                let items = self.pop_to_mark()?;
                self.stack.push(Val::Tuple(Rc::new(items)));
            }
            b'l' => {
                let items = self.pop_to_mark()?;
                self.stack.push(Val::List(Rc::new(RefCell::new(items))));
            }
            0x91 => {
                let items = self.pop_to_mark()?;
                self.stack.push(Val::Set(Rc::new(RefCell::new(items))));
            }
            b'd' => {
                let items = self.pop_to_mark()?;
                let pairs = pairs(items)?;
                self.stack.push(Val::Dict(Rc::new(RefCell::new(pairs))));
            }
            b'a' => {
                let item = self.pop()?;
                self.append(vec![item])?;
            }
            b'e' => {
                let items = self.pop_to_mark()?;
                self.append(items)?;
            }
            0x90 => {
                let items = self.pop_to_mark()?;
                match self.top()? {
                    Val::Set(s) => s.borrow_mut().extend(items),
                    other => return Err(format!("cannot add items to a {}", other.kind())),
                }
            }
            b's' => {
                let items = self.pop_n(2)?;
                self.set_items(pairs(items)?)?;
            }
            b'u' => {
                let items = self.pop_to_mark()?;
                self.set_items(pairs(items)?)?;
            }
            b'0' => {
                self.pop()?;
            }
            b'1' => {
                self.pop_to_mark()?;
            }
            b'2' => {
                let v = self.top()?.clone();
                self.stack.push(v);
            }
            b'q' => {
                let i = self.take(1, "its memo index")?[0] as u32;
                self.memo_put(i)?;
            }
            b'r' => {
                let i = u32::from_le_bytes(self.array::<4>("its memo index")?);
                self.memo_put(i)?;
            }
            0x94 => {
                let i = u32::try_from(self.memo.len()).map_err(|_| "memo is full".to_string())?;
                self.memo_put(i)?;
            }
            b'h' => {
                let i = self.take(1, "its memo index")?[0] as u32;
                self.memo_get(i)?;
            }
            b'j' => {
                let i = u32::from_le_bytes(self.array::<4>("its memo index")?);
                self.memo_get(i)?;
            }
            b'c' => {
                let module = self.line("its module name")?;
                let name = self.line("its global name")?;
                self.stack.push(Val::Global(Rc::new((module, name))));
            }
            0x93 => {
                let name = self.pop()?;
                let module = self.pop()?;
                let (Val::Str(module), Val::Str(name)) = (module, name) else {
                    return Err("module and name are not both str".into());
                };
                self.stack.push(Val::Global(Rc::new((module.to_string(), name.to_string()))));
            }
            b'R' => {
                let args = self.pop()?;
                let callable = self.pop()?;
                let result = call(&callable, &args)?;
                self.stack.push(result);
            }
            0x81 => {
                let _args = self.pop()?;
                let class = self.pop()?;
                self.stack.push(opaque_instance(&class));
            }
            0x92 => {
                let _kwargs = self.pop()?;
                let _args = self.pop()?;
                let class = self.pop()?;
                self.stack.push(opaque_instance(&class));
            }
            b'b' => {
                let state = self.pop()?;
                build(self.top()?, &state)?;
            }
            _ => {
                return Err("opcode not supported by this reader (protocol-0 text, persistent ids, \
                            extension codes and out-of-band buffers are not read)"
                    .into())
            }
        }
        Ok(false)
    }

    /// Takes `n` bytes, or explains how short the file is.
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let remaining = self.input.len() - self.pos;
        if n > remaining {
            return Err(format!("truncated: {what} needs {n} bytes, the file has {remaining} left"));
        }
        let out = &self.input[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], String> {
        Ok(self.take(N, what)?.try_into().expect("take returned N bytes"))
    }

    /// A u64 length checked against what remains, so that it never drives an allocation.
    fn checked_length(&self, n: u64, what: &str) -> Result<usize, String> {
        let remaining = self.input.len() - self.pos;
        match usize::try_from(n) {
            Ok(n) if n <= remaining => Ok(n),
            _ => Err(format!("truncated: {what} needs {n} bytes, the file has {remaining} left")),
        }
    }

    fn length_i32(&mut self, what: &str) -> Result<usize, String> {
        let n = i32::from_le_bytes(self.array::<4>(what)?);
        usize::try_from(n).map_err(|_| format!("negative length {n}"))
    }

    /// A newline-terminated ASCII argument (GLOBAL, INT, LONG).
    fn line(&mut self, what: &str) -> Result<String, String> {
        let rest = &self.input[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n').ok_or_else(|| format!("truncated: {what} has no end of line"))?;
        self.pos += end + 1;
        String::from_utf8(rest[..end].to_vec()).map_err(|_| format!("{what} is not text"))
    }

    fn push_str(&mut self, n: u64) -> Result<(), String> {
        let n = self.checked_length(n, "its data")?;
        let raw = self.take(n, "its data")?;
        // Python may write lone surrogates; they cannot be Rust text and become U+FFFD.
        let text: Rc<str> = match std::str::from_utf8(raw) {
            Ok(s) => Rc::from(s),
            Err(_) => Rc::from(String::from_utf8_lossy(raw).as_ref()),
        };
        self.stack.push(Val::Str(text));
        Ok(())
    }

    fn push_bytes(&mut self, n: u64) -> Result<(), String> {
        let n = self.checked_length(n, "its data")?;
        let raw = self.take(n, "its data")?;
        self.stack.push(Val::Bytes(Rc::new(raw.to_vec())));
        Ok(())
    }

    fn pop(&mut self) -> Result<Val, String> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err("stack underflow: no value to take".into());
        }
        Ok(self.stack.pop().expect("length checked"))
    }

    fn pop_n(&mut self, n: usize) -> Result<Vec<Val>, String> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() < floor + n {
            return Err(format!("stack underflow: needs {n} values"));
        }
        Ok(self.stack.split_off(self.stack.len() - n))
    }

    fn pop_to_mark(&mut self) -> Result<Vec<Val>, String> {
        let mark = self.marks.pop().ok_or("no MARK to collect items from")?;
        Ok(self.stack.split_off(mark))
    }

    fn top(&self) -> Result<&Val, String> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err("stack underflow: no value to act on".into());
        }
        Ok(self.stack.last().expect("length checked"))
    }

    fn memo_put(&mut self, i: u32) -> Result<(), String> {
        let v = self.top()?.clone();
        self.memo.insert(i, v);
        Ok(())
    }

    fn memo_get(&mut self, i: u32) -> Result<(), String> {
        let v = self.memo.get(&i).ok_or_else(|| format!("memo entry {i} was never stored"))?.clone();
        self.stack.push(v);
        Ok(())
    }

    fn append(&mut self, items: Vec<Val>) -> Result<(), String> {
        match self.top()? {
            Val::List(l) => l.borrow_mut().extend(items),
            Val::Obj(o) if matches!(&*o.borrow(), Obj::Opaque(_)) => {} // an unknown list-like class
            other => return Err(format!("cannot append to a {}", other.kind())),
        }
        Ok(())
    }

    fn set_items(&mut self, items: Vec<(Val, Val)>) -> Result<(), String> {
        match self.top()? {
            Val::Dict(d) => d.borrow_mut().extend(items),
            Val::Obj(o) if matches!(&*o.borrow(), Obj::Opaque(_)) => {} // an unknown dict-like class
            other => return Err(format!("cannot set items of a {}", other.kind())),
        }
        Ok(())
    }
}

fn pairs(items: Vec<Val>) -> Result<Vec<(Val, Val)>, String> {
    if !items.len().is_multiple_of(2) {
        return Err(format!("{} items do not make key/value pairs", items.len()));
    }
    let mut it = items.into_iter();
    let mut out = Vec::new();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

/// A little-endian two's-complement int of any width (LONG1, LONG4).
fn long_from_le(bytes: &[u8]) -> Val {
    if bytes.len() > 8 {
        return Val::BigInt(bytes.len());
    }
    if bytes.is_empty() {
        return Val::Int(0);
    }
    let negative = bytes[bytes.len() - 1] & 0x80 != 0;
    let mut buf = [if negative { 0xff } else { 0 }; 8];
    buf[..bytes.len()].copy_from_slice(bytes);
    Val::Int(i64::from_le_bytes(buf))
}

/// The decimal argument of INT (`I01` and `I00` are protocol 1's True and False) or LONG (`123L`).
fn text_int(line: &str, long: bool) -> Result<Val, String> {
    if !long {
        match line {
            "01" => return Ok(Val::Bool(true)),
            "00" => return Ok(Val::Bool(false)),
            _ => {}
        }
    }
    let digits = line.strip_suffix('L').unwrap_or(line);
    let valid = !digits.is_empty() && digits.trim_start_matches('-').bytes().all(|b| b.is_ascii_digit());
    if !valid {
        return Err(format!("{line:?} is not an integer"));
    }
    Ok(digits.parse::<i64>().map(Val::Int).unwrap_or(Val::BigInt(digits.len())))
}

fn new_obj(obj: Obj) -> Val {
    Val::Obj(Rc::new(RefCell::new(obj)))
}

fn opaque_instance(class: &Val) -> Val {
    let what = match class {
        Val::Global(g) => format!("instance of {}.{}", g.0, g.1),
        other => format!("instance of a {}", other.kind()),
    };
    new_obj(Obj::Opaque(what))
}

fn is_numpy_module(module: &str, sub: &str) -> bool {
    let sub_of = |root: &str| {
        module.strip_prefix(root).is_some_and(|rest| rest == sub || rest == format!("{sub}_umath").as_str())
    };
    sub_of("numpy.core.") || sub_of("numpy._core.")
}

/// REDUCE: the callables that build data, recognised by name; anything else is opaque.
fn call(callable: &Val, args: &Val) -> Result<Val, String> {
    let Val::Global(g) = callable else {
        return Ok(new_obj(Obj::Opaque(format!("result of calling a {}", callable.kind()))));
    };
    let (module, name) = (g.0.as_str(), g.1.as_str());
    let empty = Vec::new();
    let args: &[Val] = match args {
        Val::Tuple(t) => t,
        Val::None => &empty,
        other => return Err(format!("arguments of {module}.{name} are a {}, not a tuple", other.kind())),
    };
    let numpy_multiarray = is_numpy_module(module, "multiarray") || module == "numpy.core._multiarray_umath";
    match name {
        "_reconstruct" if numpy_multiarray => Ok(new_obj(Obj::PendingArray)),
        "scalar" if numpy_multiarray => numpy_scalar(args),
        "_frombuffer" if is_numpy_module(module, "numeric") => numpy_frombuffer(args),
        "dtype" if module == "numpy" || module.starts_with("numpy.") => {
            let code = args.first().and_then(Val::text).ok_or("numpy.dtype needs a type code")?;
            Ok(new_obj(Obj::Dtype(DType::parse(&code)?)))
        }
        "encode" if module == "_codecs" => codecs_encode(args),
        "bytearray" | "bytes" if module == "builtins" || module == "__builtin__" => builtin_bytes(args),
        "set" | "frozenset" if module == "builtins" || module == "__builtin__" => {
            let items = match args.first() {
                Some(Val::List(l)) => l.borrow().clone(),
                _ => Vec::new(),
            };
            Ok(Val::Set(Rc::new(RefCell::new(items))))
        }
        "OrderedDict" if module == "collections" => Ok(Val::Dict(Rc::default())),
        _ => Ok(new_obj(Obj::Opaque(format!("instance of {module}.{name}")))),
    }
}

/// `_codecs.encode(text, 'latin1')`: how Python 3 writes bytes at protocol 2 (code points are bytes).
fn codecs_encode(args: &[Val]) -> Result<Val, String> {
    let text = match args.first() {
        Some(Val::Str(s)) => s.clone(),
        _ => return Err("_codecs.encode needs a str".into()),
    };
    let encoding = args.get(1).and_then(Val::text).unwrap_or_else(|| "utf-8".into());
    Ok(Val::Bytes(Rc::new(encode_text(&text, &encoding)?)))
}

fn encode_text(text: &str, encoding: &str) -> Result<Vec<u8>, String> {
    match encoding.to_ascii_lowercase().replace('_', "-").as_str() {
        "latin1" | "latin-1" | "iso-8859-1" | "iso8859-1" => latin1_bytes(text),
        "utf-8" | "utf8" => Ok(text.as_bytes().to_vec()),
        other => Err(format!("text encoding {other:?} is not supported")),
    }
}

/// The code points of a text below 256 as bytes. Protocol 2 sends all array data this way, so this
/// works on the UTF-8 directly: code points 0x80..=0xFF are the two-byte sequences C2/C3 xx.
fn latin1_bytes(text: &str) -> Result<Vec<u8>, String> {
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
                return Err(format!("character U+{:04X} is not latin-1", c as u32));
            }
        }
        i += 1;
    }
    Ok(out)
}

/// `bytearray(...)` / `bytes(...)` as written below protocol 5.
fn builtin_bytes(args: &[Val]) -> Result<Val, String> {
    let bytes = match args {
        [] => Vec::new(),
        [Val::Bytes(b)] => b.to_vec(),
        [Val::Str(s), enc] => encode_text(s, &enc.text().unwrap_or_else(|| "utf-8".into()))?,
        [Val::List(l)] => l
            .borrow()
            .iter()
            .map(|v| match v {
                Val::Int(i) => u8::try_from(*i).map_err(|_| format!("byte value {i} is out of range")),
                other => Err(format!("byte value is a {}", other.kind())),
            })
            .collect::<Result<_, _>>()?,
        _ => return Err("unrecognised arguments to bytearray".into()),
    };
    Ok(Val::Bytes(Rc::new(bytes)))
}

/// The dtype object an argument refers to, with its BUILD state applied.
fn dtype_arg(v: Option<&Val>, what: &str) -> Result<DType, String> {
    if let Some(Val::Obj(o)) = v {
        if let Obj::Dtype(d) = &*o.borrow() {
            return Ok(d.clone());
        }
    }
    Err(format!("{what} is not a numpy dtype"))
}

/// Bytes of array data: bytes, or (protocol 2 without `_codecs`) a latin-1 str.
fn data_arg(v: Option<&Val>, what: &str) -> Result<Vec<u8>, String> {
    match v {
        Some(Val::Bytes(b)) => Ok(b.to_vec()),
        Some(Val::Str(s)) => encode_text(s, "latin1"),
        Some(other) => Err(format!("{what} is a {}, not bytes", other.kind())),
        None => Err(format!("{what} is missing")),
    }
}

fn shape_arg(v: Option<&Val>) -> Result<Vec<usize>, String> {
    let items: Vec<Val> = match v {
        Some(Val::Tuple(t)) => t.to_vec(),
        Some(Val::List(l)) => l.borrow().clone(),
        Some(Val::Int(n)) => vec![Val::Int(*n)],
        _ => return Err("array shape is not a tuple".into()),
    };
    items
        .iter()
        .map(|d| match d {
            Val::Int(n) => usize::try_from(*n).map_err(|_| format!("array dimension {n} is negative")),
            other => Err(format!("array dimension is a {}", other.kind())),
        })
        .collect()
}

/// `numpy.core.multiarray.scalar(dtype, data)`: a numpy scalar, kept as a 0-d array.
fn numpy_scalar(args: &[Val]) -> Result<Val, String> {
    let dtype = dtype_arg(args.first(), "scalar dtype")?;
    if dtype.kind == 'O' {
        return Ok(new_obj(Obj::Opaque("numpy object scalar".into())));
    }
    let data = data_arg(args.get(1), "scalar data")?;
    Ok(new_obj(Obj::Array(NdArray::new(Vec::new(), dtype, false, data)?)))
}

/// `numpy.core.numeric._frombuffer(buffer, dtype, shape, order)`: protocol 5's arrays.
fn numpy_frombuffer(args: &[Val]) -> Result<Val, String> {
    let data = data_arg(args.first(), "array buffer")?;
    let dtype = dtype_arg(args.get(1), "array dtype")?;
    let shape = shape_arg(args.get(2))?;
    let fortran = match args.get(3).and_then(Val::text).as_deref() {
        Some("F") => true,
        Some("C") | None => false,
        Some(other) => return Err(format!("array order {other:?} is neither C nor F")),
    };
    Ok(new_obj(Obj::Array(NdArray::new(shape, dtype, fortran, data)?)))
}

/// BUILD: fills numpy arrays and dtypes from their state; other objects ignore it.
fn build(target: &Val, state: &Val) -> Result<(), String> {
    let Val::Obj(o) = target else {
        return match target {
            Val::Dict(_) | Val::List(_) | Val::Set(_) => Ok(()), // slot state of a container subclass
            other => Err(format!("cannot apply state to a {}", other.kind())),
        };
    };
    let mut obj = o.borrow_mut();
    match &mut *obj {
        Obj::Dtype(d) => d.set_state(state),
        Obj::PendingArray => {
            *obj = array_from_state(state)?;
            Ok(())
        }
        Obj::Array(_) => Err("array state given twice".into()),
        Obj::Opaque(_) => Ok(()),
    }
}

/// `ndarray.__setstate__`: `(version, shape, dtype, is_fortran, data)`, or the 4-tuple without
/// the version that old numpy wrote.
fn array_from_state(state: &Val) -> Result<Obj, String> {
    let Val::Tuple(items) = state else { return Err("array state is not a tuple".into()) };
    let items: &[Val] = match items.len() {
        5 => &items[1..],
        4 => items,
        n => return Err(format!("array state has {n} items, expected 4 or 5")),
    };
    let shape = shape_arg(items.first())?;
    let dtype = dtype_arg(items.get(1), "array dtype")?;
    let fortran = match &items[2] {
        Val::Bool(b) => *b,
        Val::Int(i) => *i != 0,
        other => return Err(format!("array order flag is a {}", other.kind())),
    };
    if dtype.kind == 'O' || matches!(items[3], Val::List(_)) {
        return Ok(Obj::Opaque("numpy object array".into()));
    }
    let data = data_arg(items.get(3), "array data")?;
    Ok(Obj::Array(NdArray::new(shape, dtype, fortran, data)?))
}

/// Copies the shared machine value into an owned tree, refusing cycles, absurd nesting, and
/// shared references repeated so often that the copy would dwarf the file ("billion laughs").
struct Copier {
    values_left: usize,
    bytes_left: usize,
}

impl Copier {
    /// A budget no honest pickle comes near: about one value per input byte, data bytes 8 times over.
    fn for_input(len: usize) -> Copier {
        Copier { values_left: len + 1024, bytes_left: len.saturating_mul(8) + (1 << 20) }
    }

    fn spend(&mut self, bytes: usize) -> Result<(), String> {
        if self.values_left == 0 || bytes > self.bytes_left {
            return Err("data expands far beyond the file (shared references repeated too often)".into());
        }
        self.values_left -= 1;
        self.bytes_left -= bytes;
        Ok(())
    }

    fn copy(&mut self, v: &Val, depth: usize) -> Result<PyValue, String> {
        if depth > MAX_DEPTH {
            return Err(format!("data nested deeper than {MAX_DEPTH} levels (or refers to itself)"));
        }
        let data_len = match v {
            Val::Str(s) => s.len(),
            Val::Bytes(b) => b.len(),
            Val::Obj(o) => match &*o.borrow() {
                Obj::Array(a) => a.data.len(),
                _ => 0,
            },
            _ => 0,
        };
        self.spend(data_len)?;
        Ok(match v {
            Val::None => PyValue::None,
            Val::Bool(b) => PyValue::Bool(*b),
            Val::Int(i) => PyValue::Int(*i),
            Val::BigInt(width) => PyValue::Opaque(format!("int wider than 64 bits ({width} digits or bytes)")),
            Val::Float(f) => PyValue::Float(*f),
            Val::Str(s) => PyValue::Str(s.to_string()),
            Val::Bytes(b) => PyValue::Bytes(b.to_vec()),
            Val::Tuple(t) => PyValue::Tuple(self.all(t, depth)?),
            Val::List(l) => PyValue::List(self.all(&l.borrow(), depth)?),
            Val::Set(s) => PyValue::Set(self.all(&s.borrow(), depth)?),
            Val::Dict(d) => PyValue::Dict(
                d.borrow()
                    .iter()
                    .map(|(k, v)| Ok((self.copy(k, depth + 1)?, self.copy(v, depth + 1)?)))
                    .collect::<Result<_, String>>()?,
            ),
            Val::Global(g) => PyValue::Global { module: g.0.clone(), name: g.1.clone() },
            Val::Obj(o) => match &*o.borrow() {
                Obj::Dtype(d) => PyValue::Dtype(d.clone()),
                Obj::PendingArray => PyValue::Opaque("numpy array without its state".into()),
                Obj::Array(a) => PyValue::Array(a.clone()),
                Obj::Opaque(what) => PyValue::Opaque(what.clone()),
            },
        })
    }

    fn all(&mut self, items: &[Val], depth: usize) -> Result<Vec<PyValue>, String> {
        items.iter().map(|i| self.copy(i, depth + 1)).collect()
    }
}

/// Opcode names from CPython's `pickletools` table, for error messages.
fn opcode_name(op: u8) -> Option<&'static str> {
    Some(match op {
        b'(' => "MARK",
        b'.' => "STOP",
        b'0' => "POP",
        b'1' => "POP_MARK",
        b'2' => "DUP",
        b'F' => "FLOAT",
        b'I' => "INT",
        b'J' => "BININT",
        b'K' => "BININT1",
        b'L' => "LONG",
        b'M' => "BININT2",
        b'N' => "NONE",
        b'P' => "PERSID",
        b'Q' => "BINPERSID",
        b'R' => "REDUCE",
        b'S' => "STRING",
        b'T' => "BINSTRING",
        b'U' => "SHORT_BINSTRING",
        b'V' => "UNICODE",
        b'X' => "BINUNICODE",
        b'a' => "APPEND",
        b'b' => "BUILD",
        b'c' => "GLOBAL",
        b'd' => "DICT",
        b'}' => "EMPTY_DICT",
        b'e' => "APPENDS",
        b'g' => "GET",
        b'h' => "BINGET",
        b'i' => "INST",
        b'j' => "LONG_BINGET",
        b'l' => "LIST",
        b']' => "EMPTY_LIST",
        b'o' => "OBJ",
        b'p' => "PUT",
        b'q' => "BINPUT",
        b'r' => "LONG_BINPUT",
        b's' => "SETITEM",
        b't' => "TUPLE",
        b')' => "EMPTY_TUPLE",
        b'u' => "SETITEMS",
        b'G' => "BINFLOAT",
        b'B' => "BINBYTES",
        b'C' => "SHORT_BINBYTES",
        0x80 => "PROTO",
        0x81 => "NEWOBJ",
        0x82 => "EXT1",
        0x83 => "EXT2",
        0x84 => "EXT4",
        0x85 => "TUPLE1",
        0x86 => "TUPLE2",
        0x87 => "TUPLE3",
        0x88 => "NEWTRUE",
        0x89 => "NEWFALSE",
        0x8a => "LONG1",
        0x8b => "LONG4",
        0x8c => "SHORT_BINUNICODE",
        0x8d => "BINUNICODE8",
        0x8e => "BINBYTES8",
        0x8f => "EMPTY_SET",
        0x90 => "ADDITEMS",
        0x91 => "FROZENSET",
        0x92 => "NEWOBJ_EX",
        0x93 => "STACK_GLOBAL",
        0x94 => "MEMOIZE",
        0x95 => "FRAME",
        0x96 => "BYTEARRAY8",
        0x97 => "NEXT_BUFFER",
        0x98 => "READONLY_BUFFER",
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value as Json;

    fn fixtures() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pickles")
    }

    /// The dict fixture in every protocol, numpy 1 and 2 spellings, and the Python 2 style.
    fn dict_fixture_names() -> Vec<String> {
        let mut names = Vec::new();
        for numpy in [1, 2] {
            for protocol in 1..=5 {
                names.push(format!("arrays_p{protocol}_np{numpy}.pkl"));
            }
            names.push(format!("arrays_py2style_np{numpy}.pkl"));
        }
        names
    }

    fn expected() -> Json {
        let text = std::fs::read_to_string(fixtures().join("arrays_expected.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    fn array<'a>(d: &'a PyValue, key: &str, file: &str) -> &'a NdArray {
        match d.dict_get(key) {
            Some(PyValue::Array(a)) => a,
            other => panic!("{file}: {key} is {other:?}, not an array"),
        }
    }

    fn check_array(a: &NdArray, want: &Json, what: &str) {
        let shape: Vec<usize> = serde_json::from_value(want["shape"].clone()).unwrap();
        assert_eq!(a.shape, shape, "{what}: shape");
        assert_eq!(a.dtype.describe(), want["dtype"].as_str().unwrap(), "{what}: dtype");
        if let Some(bits) = want.get("f64_bits") {
            let want64: Vec<f64> = bits
                .as_array()
                .unwrap()
                .iter()
                .map(|b| f64::from_bits(u64::from_str_radix(b.as_str().unwrap(), 16).unwrap()))
                .collect();
            assert_eq!(a.to_f64().unwrap(), want64, "{what}: float64 values");
            let want32: Vec<f32> = serde_json::from_value::<Vec<f64>>(want["f32_values"].clone())
                .unwrap()
                .into_iter()
                .map(|v| v as f32)
                .collect();
            assert_eq!(a.to_f32().unwrap(), want32, "{what}: float32 values");
        } else if let Some(values) = want.get("c_order_values") {
            let want_i: Vec<i64> = values.as_array().unwrap().iter().map(|v| v.as_i64().or(v.as_bool().map(i64::from)).unwrap()).collect();
            assert_eq!(a.to_i64().unwrap(), want_i, "{what}: integer values");
            assert!(a.to_f32().is_err(), "{what}: an integer array must not pass as float");
        }
        if let Some(text) = want.get("text") {
            assert_eq!(a.text().as_deref(), text.as_str(), "{what}: text");
        }
    }

    #[test]
    fn arrays_written_by_numpy_read_back_exactly_in_every_protocol() {
        let want = expected();
        for name in dict_fixture_names() {
            let d = load_file(&fixtures().join(&name)).unwrap_or_else(|e| panic!("{e}"));
            for (key, w) in want["arrays"].as_object().unwrap() {
                check_array(array(&d, key, &name), w, &format!("{name}: {key}"));
            }
            // the shared array and its alias are the same values
            assert_eq!(array(&d, "alias_of_f4_c_2x3", &name), array(&d, "f4_c_2x3", &name));
            assert!(array(&d, "f8_f_8x3", &name).fortran_order, "{name}");
        }
    }

    #[test]
    fn plain_values_read_back_in_every_protocol() {
        let want = expected();
        for name in dict_fixture_names() {
            let d = load_file(&fixtures().join(&name)).unwrap();
            let get = |k: &str| d.dict_get(k).unwrap_or_else(|| panic!("{name}: no key {k}"));
            for (k, v) in want["texts"].as_object().unwrap() {
                assert_eq!(get(k).as_text().as_deref(), v.as_str(), "{name}: {k}");
            }
            for (k, v) in want["ints"].as_object().unwrap() {
                assert_eq!(get(k), &PyValue::Int(v.as_i64().unwrap()), "{name}: {k}");
            }
            assert_eq!(get("float"), &PyValue::Float(0.125), "{name}");
            assert_eq!(get("true"), &PyValue::Bool(true), "{name}");
            assert_eq!(get("false"), &PyValue::Bool(false), "{name}");
            assert_eq!(get("none"), &PyValue::None, "{name}");
            for (k, v) in want["bytes"].as_object().unwrap() {
                let bytes: Vec<u8> = serde_json::from_value(v.clone()).unwrap();
                assert_eq!(get(k), &PyValue::Bytes(bytes), "{name}: {k}");
            }
            for k in want["opaque"].as_array().unwrap() {
                let k = k.as_str().unwrap();
                assert!(matches!(get(k), PyValue::Opaque(_)), "{name}: {k} is {:?}", get(k));
            }
            let PyValue::List(list) = get("list") else { panic!("{name}: list") };
            assert_eq!(list[..2], [PyValue::Int(1), PyValue::Float(2.5)], "{name}");
            assert_eq!(list[2].as_text().as_deref(), Some("x"), "{name}");
            assert_eq!(get("tuple"), &PyValue::Tuple(vec![PyValue::Int(1), PyValue::None]), "{name}");
            let inner = get("nested").dict_get("inner").unwrap();
            let PyValue::Array(inner) = inner else { panic!("{name}: nested.inner") };
            assert_eq!(inner.to_f32().unwrap(), vec![1.0, 2.0], "{name}");
            let ordered = get("ordered");
            assert_eq!(ordered.dict_get("a"), Some(&PyValue::Int(1)), "{name}");
            assert_eq!(ordered.dict_get("b"), Some(&PyValue::Float(2.0)), "{name}");
        }
    }

    #[test]
    fn python2_pickles_carry_data_as_binstring() {
        // the fixture must really exercise SHORT_BINSTRING and BINSTRING (the 21x3 array is 504 bytes)
        let raw = std::fs::read(fixtures().join("arrays_py2style_np2.pkl")).unwrap();
        assert!(raw.windows(10).any(|w| w == b"U\x08f4_c_2x3"), "keys are SHORT_BINSTRING");
        assert!(raw.windows(5).any(|w| w == [b'T', 0xf8, 0x01, 0, 0]), "504 bytes of data as BINSTRING");
        assert!(!raw.windows(7).any(|w| w == b"_codecs"), "no _codecs.encode in a Python 2 pickle");
    }

    #[test]
    fn opcodes_numpy_rarely_writes_are_read() {
        // BINUNICODE8, BINBYTES8, BYTEARRAY8 lengths, LONG4, BININT2, DUP, POP, LONG_BINPUT/GET,
        // EMPTY_SET + ADDITEMS, FROZENSET, DICT, LIST, TUPLE, POP_MARK.
        let mut p = vec![0x80, 4, b'('];
        p.extend([0x8d]);
        p.extend(3u64.to_le_bytes());
        p.extend(b"abc");
        p.extend([0x8e]);
        p.extend(2u64.to_le_bytes());
        p.extend([1, 2]);
        p.extend([0x8b]);
        p.extend(9i32.to_le_bytes());
        p.extend([0u8; 8]);
        p.push(1); // a 9-byte int: too wide, opaque
        p.extend([b'M', 0x34, 0x12]);
        p.extend([b'K', 7, b'2', b'0']); // DUP then POP leaves one 7
        p.extend([b'r']);
        p.extend(70000u32.to_le_bytes());
        p.extend([b'j']);
        p.extend(70000u32.to_le_bytes());
        p.extend([0x8f, b'(', b'K', 5, 0x90]);
        p.extend([b'(', b'K', 6, 0x91]);
        p.extend([b'(', b'K', 1, b'K', 2, b'd']);
        p.extend([b'(', b'K', 3, b'l']);
        p.extend([b'(', b'K', 9, b'1']); // POP_MARK drops the 9
        p.extend([b'l', b'.']);
        let v = parse(&p).unwrap();
        let PyValue::List(items) = v else { panic!("{v:?}") };
        assert_eq!(items[0], PyValue::Str("abc".into()));
        assert_eq!(items[1], PyValue::Bytes(vec![1, 2]));
        assert!(matches!(items[2], PyValue::Opaque(_)));
        assert_eq!(items[3], PyValue::Int(0x1234));
        assert_eq!(items[4..6], [PyValue::Int(7), PyValue::Int(7)]);
        assert_eq!(items[6], PyValue::Set(vec![PyValue::Int(5)]));
        assert_eq!(items[7], PyValue::Set(vec![PyValue::Int(6)]));
        assert_eq!(items[8], PyValue::Dict(vec![(PyValue::Int(1), PyValue::Int(2))]));
        assert_eq!(items[9], PyValue::List(vec![PyValue::Int(3)]));
        assert_eq!(items.len(), 10);
    }

    #[test]
    fn every_truncation_is_an_error_naming_a_byte() {
        let raw = std::fs::read(fixtures().join("arrays_p4_np2.pkl")).unwrap();
        for len in 1..raw.len() {
            let e = parse(&raw[..len]).expect_err(&format!("a {len}-byte prefix must not parse"));
            assert!(e.contains("truncated") && e.contains("byte"), "prefix {len}: {e}");
        }
    }

    #[test]
    fn corrupted_bytes_give_errors_not_panics() {
        let raw = std::fs::read(fixtures().join("arrays_p2_np2.pkl")).unwrap();
        let mut state: u64 = 0x9e3779b97f4a7c15;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut failures = 0;
        for _ in 0..3000 {
            let mut bytes = raw.clone();
            for _ in 0..1 + next() % 3 {
                let at = (next() % bytes.len() as u64) as usize;
                bytes[at] = next() as u8;
            }
            failures += parse(&bytes).is_err() as usize;
        }
        assert!(failures > 0, "random corruption never produced an error");
    }

    #[test]
    fn bogus_lengths_allocate_nothing() {
        for op in [0x8e_u8, 0x8d, 0x96] {
            let mut p = vec![0x80, 5, op];
            p.extend((1u64 << 62).to_le_bytes());
            let e = parse(&p).unwrap_err();
            assert!(e.contains("byte 2") && e.contains("truncated") && e.contains("4611686018427387904"), "{e}");
        }
        let e = parse(&[0x80, 2, b'T', 0xff, 0xff, 0xff, 0xff]).unwrap_err();
        assert!(e.contains("BINSTRING") && e.contains("negative length"), "{e}");
        // a shape far larger than its data
        let mut p = b"\x80\x02cnumpy\ndtype\nX\x02\x00\x00\x00f8\x85R".to_vec();
        p.extend(b"q\x00cnumpy._core.numeric\n_frombuffer\n(C\x08\x00\x00\x00\x00\x00\x00\x00\x00h\x00");
        p.extend(b"\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x10\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x10\x86X\x01\x00\x00\x00CtR.");
        let e = parse(&p).unwrap_err();
        assert!(e.contains("array data holds 8 bytes") && e.contains("more than fits"), "{e}");
    }

    #[test]
    fn files_that_are_not_pickles_are_named_as_such() {
        let dir = std::env::temp_dir().join(format!("gpg-pickle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in [("text.pkl", &b"handPose 1 2 3\n"[..]), ("npy.pkl", b"\x93NUMPY\x01\x00"), ("empty.pkl", b"")] {
            let path = dir.join(name);
            std::fs::write(&path, bytes).unwrap();
            let e = load_file(&path).unwrap_err().to_string();
            assert!(e.contains(&path.display().to_string()) && e.contains("not a pickle"), "{e}");
        }
        let missing = dir.join("missing.pkl");
        let e = load_file(&missing).unwrap_err().to_string();
        assert!(e.contains("missing.pkl") && e.contains("cannot read"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn unsupported_and_unknown_opcodes_are_named_with_their_offset() {
        let e = parse(b"\x80\x02NP1\n.").unwrap_err();
        assert!(e.starts_with("byte 3: PERSID:") && e.contains("not supported"), "{e}");
        let e = parse(b"\x80\x05\x97.").unwrap_err();
        assert!(e.starts_with("byte 2: NEXT_BUFFER:"), "{e}");
        let e = parse(b"\x80\x02N\xff.").unwrap_err();
        assert!(e.starts_with("byte 3: 0xff is not a pickle opcode"), "{e}");
        let e = parse(b"\x80\x06N.").unwrap_err();
        assert!(e.contains("protocol 6"), "{e}");
    }

    #[test]
    fn malformed_programs_are_errors() {
        let e = parse(b"\x80\x02a.").unwrap_err();
        assert!(e.starts_with("byte 2: APPEND: stack underflow"), "{e}");
        let e = parse(b"\x80\x02h\x05.").unwrap_err();
        assert!(e.contains("BINGET") && e.contains("memo entry 5"), "{e}");
        let e = parse(b"\x80\x02Nt.").unwrap_err();
        assert!(e.contains("TUPLE") && e.contains("no MARK"), "{e}");
        // a list containing itself
        let e = parse(b"\x80\x02]q\x00h\x00a.").unwrap_err();
        assert!(e.contains("nested deeper"), "{e}");
        // 60 levels of lists holding the level below twice: 2^60 values from a few hundred bytes
        let mut p = b"\x80\x02]".to_vec();
        for _ in 0..60 {
            p.extend(b"q\x00(h\x00h\x00l");
        }
        p.push(b'.');
        let e = parse(&p).unwrap_err();
        assert!(e.contains("expands far beyond the file"), "{e}");
    }

    #[test]
    fn latin1_text_becomes_its_code_points() {
        let all: String = (0u8..=255).map(char::from).collect();
        assert_eq!(latin1_bytes(&all).unwrap(), (0u8..=255).collect::<Vec<_>>());
        let e = latin1_bytes("ab\u{100}").unwrap_err();
        assert!(e.contains("U+0100"), "{e}");
    }

    #[test]
    fn dtype_codes_and_state() {
        let d = DType::parse("U15").unwrap();
        assert_eq!((d.kind, d.itemsize), ('U', 60));
        assert_eq!(DType::parse(">f4").unwrap().byte_order, ByteOrder::Big);
        assert_eq!(DType::parse("b1").unwrap().describe(), "|b1");
        assert!(DType::parse("fx").is_err());
        assert_eq!(python_shape(&[]), "()");
        assert_eq!(python_shape(&[3]), "(3,)");
        assert_eq!(python_shape(&[21, 3]), "(21, 3)");
    }
}
