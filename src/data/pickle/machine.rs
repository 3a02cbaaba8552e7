//! The pickle virtual machine: a stack, marks and a memo, driven by one opcode at a time.

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

use super::budget::{Budget, Expands};
use super::callables::{self, CallError, Obj};
use super::opcode::Opcode as Op;
use super::FormatError;

/// Values on the machine's stack. Containers and objects are shared (`Rc`), because the memo and
/// later opcodes (APPENDS, SETITEMS, BUILD) must see and change the same object.
#[derive(Debug, Clone)]
pub(super) enum Val {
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

impl Val {
    /// The value as text (a `str`, or bytes that are UTF-8), without copying it.
    pub(super) fn text(&self) -> Option<&str> {
        match self {
            Val::Str(s) => Some(s),
            Val::Bytes(b) => std::str::from_utf8(b).ok(),
            _ => None,
        }
    }

    pub(super) fn kind(&self) -> &'static str {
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

    fn is_container(&self) -> bool {
        matches!(self, Val::Tuple(_) | Val::List(_) | Val::Set(_) | Val::Dict(_))
    }

    /// Drops what a list, set or dict holds (see [`Machine`]'s `Drop`).
    fn clear_items(&self) {
        match self {
            Val::List(items) | Val::Set(items) => items.borrow_mut().clear(),
            Val::Dict(pairs) => pairs.borrow_mut().clear(),
            _ => {}
        }
    }
}

/// Why one opcode cannot be executed.
#[derive(Debug, thiserror::Error)]
pub enum OpError {
    #[error("truncated: {what} needs {needed} bytes, the file has {left} left")]
    Truncated { what: &'static str, needed: u64, left: usize },
    #[error("truncated: {what} has no end of line")]
    NoEndOfLine { what: &'static str },
    #[error("{what} is not text")]
    NotText { what: &'static str },
    #[error("negative length {0}")]
    NegativeLength(i32),
    #[error("{0:?} is not an integer")]
    NotAnInteger(String),
    #[error("protocol {0} is newer than this reader knows (5)")]
    NewerProtocol(u8),
    #[error(
        "opcode not supported by this reader (protocol-0 text, persistent ids, extension codes and out-of-band buffers are not read)"
    )]
    Unsupported,
    #[error("stack underflow: no value to take")]
    NothingToTake,
    #[error("stack underflow: needs {0} values")]
    TooFewValues(usize),
    #[error("stack underflow: no value to act on")]
    NothingToActOn,
    #[error("no MARK to collect items from")]
    NoMark,
    #[error("memo is full")]
    MemoFull,
    #[error("memo entry {0} was never stored")]
    NotInMemo(u32),
    #[error("{0} items do not make key/value pairs")]
    OddItems(usize),
    #[error("cannot {action} a {kind}")]
    WrongTarget { action: &'static str, kind: &'static str },
    #[error("module and name are not both str")]
    GlobalNotText,
    #[error(transparent)]
    Call(#[from] CallError),
    #[error(transparent)]
    Expands(#[from] Expands),
}

/// The machine over one file's bytes.
///
/// It holds every container it makes until it is dropped, and then empties them before freeing
/// them, newest first. So no drop during a run frees more than one value (a hostile file nesting a
/// million tuples cannot overflow the stack when they are freed), and the cycles a file can make
/// (a list appended to itself) are broken rather than leaked.
pub(super) struct Machine<'a> {
    input: &'a [u8],
    pos: usize,
    stack: Vec<Val>,
    /// Stack lengths at each MARK.
    marks: Vec<usize>,
    memo: HashMap<u32, Val>,
    containers: Vec<Val>,
    pub(super) budget: Budget,
}

impl Drop for Machine<'_> {
    fn drop(&mut self) {
        self.stack.clear();
        self.memo.clear();
        self.containers.iter().for_each(Val::clear_items);
        // a tuple holds only older containers, each still held here until its turn
        while self.containers.pop().is_some() {}
    }
}

impl<'a> Machine<'a> {
    pub(super) fn new(input: &'a [u8]) -> Machine<'a> {
        Machine {
            input,
            pos: 0,
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            containers: Vec::new(),
            budget: Budget::for_input(input.len()),
        }
    }

    /// Runs to the STOP opcode and returns the value it leaves.
    pub(super) fn run(&mut self) -> Result<Val, FormatError> {
        loop {
            let at = self.pos;
            let Some(&byte) = self.input.get(at) else { return Err(FormatError::NoStop { at }) };
            self.pos += 1;
            let opcode = Op::from_byte(byte).ok_or(FormatError::UnknownOpcode { at, byte })?;
            let done =
                self.step(opcode).map_err(|source| FormatError::Opcode { at, opcode, source })?;
            if done {
                return self.pop().map_err(|source| FormatError::Opcode { at, opcode, source });
            }
        }
    }

    /// Executes one opcode; true at STOP.
    fn step(&mut self, op: Op) -> Result<bool, OpError> {
        match op {
            Op::Stop => return Ok(true),
            Op::Proto => {
                let version = self.take(1, "its protocol version")?[0];
                if version > 5 {
                    return Err(OpError::NewerProtocol(version));
                }
            }
            Op::Frame => {
                self.take(8, "its frame length")?; // framing is only a read-ahead hint
            }
            Op::None => self.stack.push(Val::None),
            Op::NewTrue => self.stack.push(Val::Bool(true)),
            Op::NewFalse => self.stack.push(Val::Bool(false)),
            Op::BinInt => {
                let v = i32::from_le_bytes(self.array::<4>("its int")?);
                self.stack.push(Val::Int(v as i64));
            }
            Op::BinInt1 => {
                let v = self.take(1, "its int")?[0];
                self.stack.push(Val::Int(v as i64));
            }
            Op::BinInt2 => {
                let v = u16::from_le_bytes(self.array::<2>("its int")?);
                self.stack.push(Val::Int(v as i64));
            }
            Op::Long1 => {
                let n = self.take(1, "its length")?[0] as usize;
                let v = long_from_le(self.take(n, "its int")?);
                self.stack.push(v);
            }
            Op::Long4 => {
                let n = self.length_i32("its length")?;
                let v = long_from_le(self.take(n, "its int")?);
                self.stack.push(v);
            }
            Op::Int => {
                let line = self.line("its int")?;
                self.stack.push(text_int(&line, false)?);
            }
            Op::Long => {
                let line = self.line("its int")?;
                self.stack.push(text_int(&line, true)?);
            }
            Op::BinFloat => {
                let v = f64::from_be_bytes(self.array::<8>("its float")?);
                self.stack.push(Val::Float(v));
            }
            Op::BinUnicode => {
                let n = u32::from_le_bytes(self.array::<4>("its length")?) as u64;
                self.push_str(n)?;
            }
            Op::ShortBinUnicode => {
                let n = self.take(1, "its length")?[0] as u64;
                self.push_str(n)?;
            }
            Op::BinUnicode8 => {
                let n = u64::from_le_bytes(self.array::<8>("its length")?);
                self.push_str(n)?;
            }
            Op::ShortBinBytes | Op::ShortBinString => {
                let n = self.take(1, "its length")?[0] as u64;
                self.push_bytes(n)?;
            }
            Op::BinBytes => {
                let n = u32::from_le_bytes(self.array::<4>("its length")?) as u64;
                self.push_bytes(n)?;
            }
            Op::BinString => {
                let n = self.length_i32("its length")? as u64;
                self.push_bytes(n)?;
            }
            Op::BinBytes8 | Op::ByteArray8 => {
                let n = u64::from_le_bytes(self.array::<8>("its length")?);
                self.push_bytes(n)?;
            }
            Op::EmptyDict => self.push_container(Val::Dict(Rc::default())),
            Op::EmptyList => self.push_container(Val::List(Rc::default())),
            Op::EmptyTuple => self.push_container(Val::Tuple(Rc::default())),
            Op::EmptySet => self.push_container(Val::Set(Rc::default())),
            Op::Mark => self.marks.push(self.stack.len()),
            Op::Tuple1 => self.push_tuple_of(1)?,
            Op::Tuple2 => self.push_tuple_of(2)?,
            Op::Tuple3 => self.push_tuple_of(3)?,
            Op::Tuple => {
                let items = self.pop_to_mark()?;
                self.push_container(Val::Tuple(Rc::new(items)));
            }
            Op::List => {
                let items = self.pop_to_mark()?;
                self.push_container(Val::List(Rc::new(RefCell::new(items))));
            }
            Op::FrozenSet => {
                let items = self.pop_to_mark()?;
                self.push_container(Val::Set(Rc::new(RefCell::new(items))));
            }
            Op::Dict => {
                let items = self.pop_to_mark()?;
                let pairs = pairs(items)?;
                self.push_container(Val::Dict(Rc::new(RefCell::new(pairs))));
            }
            Op::Append => {
                let item = self.pop()?;
                self.append(vec![item])?;
            }
            Op::Appends => {
                let items = self.pop_to_mark()?;
                self.append(items)?;
            }
            Op::AddItems => {
                let items = self.pop_to_mark()?;
                match self.top()? {
                    Val::Set(s) => s.borrow_mut().extend(items),
                    other => {
                        return Err(OpError::WrongTarget {
                            action: "add items to",
                            kind: other.kind(),
                        })
                    }
                }
            }
            Op::SetItem => {
                let items = self.pop_n(2)?;
                self.set_items(pairs(items)?)?;
            }
            Op::SetItems => {
                let items = self.pop_to_mark()?;
                self.set_items(pairs(items)?)?;
            }
            Op::Pop => {
                self.pop()?;
            }
            Op::PopMark => {
                self.pop_to_mark()?;
            }
            Op::Dup => {
                let v = self.top()?.clone();
                self.stack.push(v);
            }
            Op::BinPut => {
                let i = self.take(1, "its memo index")?[0] as u32;
                self.memo_put(i)?;
            }
            Op::LongBinPut => {
                let i = u32::from_le_bytes(self.array::<4>("its memo index")?);
                self.memo_put(i)?;
            }
            Op::Memoize => {
                let i = u32::try_from(self.memo.len()).map_err(|_| OpError::MemoFull)?;
                self.memo_put(i)?;
            }
            Op::BinGet => {
                let i = self.take(1, "its memo index")?[0] as u32;
                self.memo_get(i)?;
            }
            Op::LongBinGet => {
                let i = u32::from_le_bytes(self.array::<4>("its memo index")?);
                self.memo_get(i)?;
            }
            Op::Global => {
                let module = self.line("its module name")?;
                let name = self.line("its global name")?;
                self.stack.push(Val::Global(Rc::new((module, name))));
            }
            Op::StackGlobal => {
                let name = self.pop()?;
                let module = self.pop()?;
                let (Val::Str(module), Val::Str(name)) = (module, name) else {
                    return Err(OpError::GlobalNotText);
                };
                self.budget.bytes(module.len() + name.len())?;
                self.stack.push(Val::Global(Rc::new((module.to_string(), name.to_string()))));
            }
            Op::Reduce => {
                let args = self.pop()?;
                let callable = self.pop()?;
                let result = callables::call(&callable, &args, &mut self.budget)?;
                self.push_container(result);
            }
            Op::NewObj => {
                let _args = self.pop()?;
                let class = self.pop()?;
                let instance = callables::opaque_instance(&class, &mut self.budget)?;
                self.stack.push(instance);
            }
            Op::NewObjEx => {
                let _kwargs = self.pop()?;
                let _args = self.pop()?;
                let class = self.pop()?;
                let instance = callables::opaque_instance(&class, &mut self.budget)?;
                self.stack.push(instance);
            }
            Op::Build => {
                let state = self.pop()?;
                let target = self.top()?.clone();
                callables::build(&target, &state, &mut self.budget)?;
            }
            Op::Float
            | Op::PersId
            | Op::BinPersId
            | Op::String
            | Op::Unicode
            | Op::Get
            | Op::Inst
            | Op::Obj
            | Op::Put
            | Op::Ext1
            | Op::Ext2
            | Op::Ext4
            | Op::NextBuffer
            | Op::ReadonlyBuffer => return Err(OpError::Unsupported),
        }
        Ok(false)
    }

    /// Pushes a value, keeping it among the machine's containers if it is one.
    fn push_container(&mut self, v: Val) {
        if v.is_container() {
            self.containers.push(v.clone());
        }
        self.stack.push(v);
    }

    fn push_tuple_of(&mut self, n: usize) -> Result<(), OpError> {
        let items = self.pop_n(n)?;
        self.push_container(Val::Tuple(Rc::new(items)));
        Ok(())
    }

    /// Takes `n` bytes, or explains how short the file is.
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], OpError> {
        let left = self.input.len() - self.pos;
        if n > left {
            return Err(OpError::Truncated { what, needed: n as u64, left });
        }
        let out = &self.input[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], OpError> {
        Ok(self.take(N, what)?.try_into().expect("take returned N bytes"))
    }

    /// A u64 length checked against what remains, so that it never drives an allocation.
    fn checked_length(&self, n: u64, what: &'static str) -> Result<usize, OpError> {
        let left = self.input.len() - self.pos;
        match usize::try_from(n) {
            Ok(n) if n <= left => Ok(n),
            _ => Err(OpError::Truncated { what, needed: n, left }),
        }
    }

    fn length_i32(&mut self, what: &'static str) -> Result<usize, OpError> {
        let n = i32::from_le_bytes(self.array::<4>(what)?);
        usize::try_from(n).map_err(|_| OpError::NegativeLength(n))
    }

    /// A newline-terminated ASCII argument (GLOBAL, INT, LONG).
    fn line(&mut self, what: &'static str) -> Result<String, OpError> {
        let rest = &self.input[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n').ok_or(OpError::NoEndOfLine { what })?;
        self.pos += end + 1;
        String::from_utf8(rest[..end].to_vec()).map_err(|_| OpError::NotText { what })
    }

    fn push_str(&mut self, n: u64) -> Result<(), OpError> {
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

    fn push_bytes(&mut self, n: u64) -> Result<(), OpError> {
        let n = self.checked_length(n, "its data")?;
        let raw = self.take(n, "its data")?;
        self.stack.push(Val::Bytes(Rc::new(raw.to_vec())));
        Ok(())
    }

    /// The lowest stack index the current MARK leaves to take from.
    fn floor(&self) -> usize {
        self.marks.last().copied().unwrap_or(0)
    }

    fn pop(&mut self) -> Result<Val, OpError> {
        if self.stack.len() <= self.floor() {
            return Err(OpError::NothingToTake);
        }
        Ok(self.stack.pop().expect("length checked"))
    }

    fn pop_n(&mut self, n: usize) -> Result<Vec<Val>, OpError> {
        if self.stack.len() < self.floor() + n {
            return Err(OpError::TooFewValues(n));
        }
        Ok(self.stack.split_off(self.stack.len() - n))
    }

    fn pop_to_mark(&mut self) -> Result<Vec<Val>, OpError> {
        let mark = self.marks.pop().ok_or(OpError::NoMark)?;
        Ok(self.stack.split_off(mark))
    }

    fn top(&self) -> Result<&Val, OpError> {
        if self.stack.len() <= self.floor() {
            return Err(OpError::NothingToActOn);
        }
        Ok(self.stack.last().expect("length checked"))
    }

    fn memo_put(&mut self, i: u32) -> Result<(), OpError> {
        let v = self.top()?.clone();
        self.memo.insert(i, v);
        Ok(())
    }

    fn memo_get(&mut self, i: u32) -> Result<(), OpError> {
        let v = self.memo.get(&i).ok_or(OpError::NotInMemo(i))?.clone();
        self.stack.push(v);
        Ok(())
    }

    fn append(&mut self, items: Vec<Val>) -> Result<(), OpError> {
        match self.top()? {
            Val::List(l) => l.borrow_mut().extend(items),
            Val::Obj(o) if matches!(&*o.borrow(), Obj::Opaque(_)) => {} // an unknown list-like class
            other => return Err(OpError::WrongTarget { action: "append to", kind: other.kind() }),
        }
        Ok(())
    }

    fn set_items(&mut self, items: Vec<(Val, Val)>) -> Result<(), OpError> {
        match self.top()? {
            Val::Dict(d) => d.borrow_mut().extend(items),
            Val::Obj(o) if matches!(&*o.borrow(), Obj::Opaque(_)) => {} // an unknown dict-like class
            other => {
                return Err(OpError::WrongTarget { action: "set items of", kind: other.kind() })
            }
        }
        Ok(())
    }
}

fn pairs(items: Vec<Val>) -> Result<Vec<(Val, Val)>, OpError> {
    if !items.len().is_multiple_of(2) {
        return Err(OpError::OddItems(items.len()));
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
fn text_int(line: &str, long: bool) -> Result<Val, OpError> {
    if !long {
        match line {
            "01" => return Ok(Val::Bool(true)),
            "00" => return Ok(Val::Bool(false)),
            _ => {}
        }
    }
    let digits = line.strip_suffix('L').unwrap_or(line);
    let valid =
        !digits.is_empty() && digits.trim_start_matches('-').bytes().all(|b| b.is_ascii_digit());
    if !valid {
        return Err(OpError::NotAnInteger(line.to_string()));
    }
    Ok(digits.parse::<i64>().map(Val::Int).unwrap_or(Val::BigInt(digits.len())))
}
