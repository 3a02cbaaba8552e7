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
//! that remain before anything is allocated, array data must match its shape exactly, the memo is a
//! map (a bogus index allocates nothing), every copy of a shared value is charged to a budget of a
//! few times the file's size, and values are freed without recursion however deep they nest.
//!
//! The parts: `opcode` names the opcodes ([`Opcode`]), `machine` runs them, `callables` builds
//! what REDUCE and BUILD make, `numpy` holds dtypes and arrays, `owned` turns the result into a
//! [`PyValue`], and `budget` bounds what the copies may cost.
//!
//! See `shared/notes/numpy-in-pickles.md` for what each protocol writes for an array.

mod budget;
mod callables;
mod machine;
mod numpy;
mod opcode;
mod owned;
mod value;

use std::path::Path;

pub use budget::Expands;
pub use callables::CallError;
pub use machine::OpError;
pub use numpy::{ByteOrder, DType, NdArray, NumpyError};
pub use opcode::Opcode;
pub use value::{python_shape, PyValue};

/// An error reading one pickle file; the message names the file and, for format errors, the byte.
#[derive(Debug, thiserror::Error)]
pub enum PickleError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}: {source}")]
    Format { file: String, source: FormatError },
}

/// Why bytes are not a pickle this reader decodes; the message names the failing byte and opcode.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    #[error("not a pickle: the file is empty")]
    Empty,
    #[error("not a pickle: it starts with bytes {head}, not the protocol header 80")]
    NotAPickle { head: String },
    #[error("truncated: the file ends at byte {at} before the STOP opcode")]
    NoStop { at: usize },
    #[error("byte {at}: 0x{byte:02x} is not a pickle opcode")]
    UnknownOpcode { at: usize, byte: u8 },
    #[error("byte {at}: {opcode}: {source}")]
    Opcode { at: usize, opcode: Opcode, source: OpError },
    #[error("data nested deeper than {max} levels (or refers to itself)")]
    TooDeep { max: usize },
    #[error(transparent)]
    Expands(#[from] Expands),
}

/// Reads and decodes one pickle file.
pub fn load_file(path: &Path) -> Result<PyValue, PickleError> {
    let file = path.display().to_string();
    let bytes =
        std::fs::read(path).map_err(|source| PickleError::Io { file: file.clone(), source })?;
    parse(&bytes).map_err(|source| PickleError::Format { file, source })
}

/// Decodes a pickle held in memory. The error names the byte offset of the failing opcode.
pub fn parse(bytes: &[u8]) -> Result<PyValue, FormatError> {
    check_looks_like_a_pickle(bytes)?;
    let mut vm = machine::Machine::new(bytes);
    let top = vm.run()?;
    owned::Copier::new(&mut vm.budget).copy(&top, 0)
}

/// Refuses files that cannot be a pickle before the machine makes a confusing error out of them.
fn check_looks_like_a_pickle(bytes: &[u8]) -> Result<(), FormatError> {
    const PROTOCOL_1_OPENERS: &[u8] = b"}]()cN";
    match bytes.first() {
        None => Err(FormatError::Empty),
        Some(0x80) => Ok(()),
        Some(b) if PROTOCOL_1_OPENERS.contains(b) => Ok(()),
        Some(_) => {
            let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
            Err(FormatError::NotAPickle { head: head.join(" ") })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::callables::latin1_bytes;
    use super::*;
    use serde_json::Value as Json;
    use std::path::PathBuf;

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
            let want_i: Vec<i64> = values
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().or(v.as_bool().map(i64::from)).unwrap())
                .collect();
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
            assert_eq!(
                get("tuple"),
                &PyValue::Tuple(vec![PyValue::Int(1), PyValue::None]),
                "{name}"
            );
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
        assert!(
            raw.windows(5).any(|w| w == [b'T', 0xf8, 0x01, 0, 0]),
            "504 bytes of data as BINSTRING"
        );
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
            let e = parse(&raw[..len])
                .expect_err(&format!("a {len}-byte prefix must not parse"))
                .to_string();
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
            let e = parse(&p).unwrap_err().to_string();
            assert!(
                e.contains("byte 2")
                    && e.contains("truncated")
                    && e.contains("4611686018427387904"),
                "{e}"
            );
        }
        let e = parse(&[0x80, 2, b'T', 0xff, 0xff, 0xff, 0xff]).unwrap_err().to_string();
        assert!(e.contains("BINSTRING") && e.contains("negative length"), "{e}");
        // a shape far larger than its data
        let mut p = b"\x80\x02cnumpy\ndtype\nX\x02\x00\x00\x00f8\x85R".to_vec();
        p.extend(
            b"q\x00cnumpy._core.numeric\n_frombuffer\n(C\x08\x00\x00\x00\x00\x00\x00\x00\x00h\x00",
        );
        p.extend(b"\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x10\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x10\x86X\x01\x00\x00\x00CtR.");
        let e = parse(&p).unwrap_err().to_string();
        assert!(e.contains("array data holds 8 bytes") && e.contains("more than fits"), "{e}");
    }

    #[test]
    fn files_that_are_not_pickles_are_named_as_such() {
        let dir = std::env::temp_dir().join(format!("gpg-pickle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in [
            ("text.pkl", &b"handPose 1 2 3\n"[..]),
            ("npy.pkl", b"\x93NUMPY\x01\x00"),
            ("empty.pkl", b""),
        ] {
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
        let e = parse(b"\x80\x02NP1\n.").unwrap_err().to_string();
        assert!(e.starts_with("byte 3: PERSID:") && e.contains("not supported"), "{e}");
        let e = parse(b"\x80\x05\x97.").unwrap_err().to_string();
        assert!(e.starts_with("byte 2: NEXT_BUFFER:"), "{e}");
        let e = parse(b"\x80\x02N\xff.").unwrap_err().to_string();
        assert!(e.starts_with("byte 3: 0xff is not a pickle opcode"), "{e}");
        let e = parse(b"\x80\x06N.").unwrap_err().to_string();
        assert!(e.contains("protocol 6"), "{e}");
    }

    #[test]
    fn malformed_programs_are_errors() {
        let e = parse(b"\x80\x02a.").unwrap_err().to_string();
        assert!(e.starts_with("byte 2: APPEND: stack underflow"), "{e}");
        let e = parse(b"\x80\x02h\x05.").unwrap_err().to_string();
        assert!(e.contains("BINGET") && e.contains("memo entry 5"), "{e}");
        let e = parse(b"\x80\x02Nt.").unwrap_err().to_string();
        assert!(e.contains("TUPLE") && e.contains("no MARK"), "{e}");
        // a list containing itself
        let e = parse(b"\x80\x02]q\x00h\x00a.").unwrap_err().to_string();
        assert!(e.contains("nested deeper"), "{e}");
        // 60 levels of lists holding the level below twice: 2^60 values from a few hundred bytes
        let mut p = b"\x80\x02]".to_vec();
        for _ in 0..60 {
            p.extend(b"q\x00(h\x00h\x00l");
        }
        p.push(b'.');
        let e = parse(&p).unwrap_err().to_string();
        assert!(e.contains("expands far beyond the file"), "{e}");
    }

    #[test]
    fn latin1_text_becomes_its_code_points() {
        let all: String = (0u8..=255).map(char::from).collect();
        assert_eq!(latin1_bytes(&all).unwrap(), (0u8..=255).collect::<Vec<_>>());
        let e = latin1_bytes("ab\u{100}").unwrap_err().to_string();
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
