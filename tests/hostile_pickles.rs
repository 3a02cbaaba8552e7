//! Hostile bytes for the pickle reader (issue 17, item 4): mutations of every real pickle under
//! tests/fixtures (numpy 1 and 2, protocols 1 to 5, Python 2, HO-3D layouts): every truncation,
//! every bit flip of one pickle per protocol, and seeded random substitutions, insertions and
//! deletions of all of them; plus crafted pickles that ask for far more than their size. Each
//! must give an error (naming the file, through the HO-3D frame reader) or a value, never a
//! panic, and never hold more memory than a bound linear in the file's size.

// FrameError is the library's own, large for the paths and strings it names (see src/lib.rs).
#![allow(clippy::result_large_err)]

mod hostile_support;

use std::path::{Path, PathBuf};

use grasp_pose_gen::data::ho3d::{read_frame, FrameContent, FrameError, ListEntry};
use grasp_pose_gen::data::pickle;
use hostile_support::*;

#[global_allocator]
static ALLOC: MeteredAlloc = MeteredAlloc;

/// The most a decoding may hold at once: the machine's stack, memo and containers take a few
/// dozen bytes per opcode (one opcode per input byte at most), copies are charged to a budget of
/// 8 bytes per input byte plus 1 MiB. Real pickles stay far below (see the figures printed).
fn allowance(input_len: usize) -> usize {
    256 * input_len + (4 << 20)
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every pickle under tests/fixtures, in a fixed order.
fn corpus() -> Vec<(String, Vec<u8>)> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|e| e == "pkl") {
                out.push(path);
            }
        }
    }
    let mut paths = Vec::new();
    walk(&repo().join("tests/fixtures"), &mut paths);
    paths.sort();
    let root = repo();
    let files: Vec<(String, Vec<u8>)> = paths
        .iter()
        .map(|p| (p.strip_prefix(&root).unwrap().display().to_string(), std::fs::read(p).unwrap()))
        .collect();
    assert!(
        files.len() >= 300,
        "the fixtures hold {} pickles: are tests/fixtures complete?",
        files.len()
    );
    files
}

/// What one decoding gave.
struct Decoded {
    error: Option<String>,
    peak: usize,
}

/// Decodes `bytes`, failing the test on a panic, an empty error, a leak or too much memory.
fn decode(case: &dyn std::fmt::Display, bytes: &[u8]) -> Decoded {
    let m = no_panic(case, || metered(|| pickle::parse(bytes).err().map(|e| e.to_string())));
    let error = m.value;
    assert!(error.as_ref().is_none_or(|e| !e.is_empty()), "{case}: an empty error message");
    assert!(
        m.peak <= allowance(bytes.len()),
        "{case}: decoding {} bytes held {} bytes at once",
        bytes.len(),
        m.peak
    );
    // the error message is all that may be left
    let message = error.as_ref().map_or(0, |e| e.capacity()) as isize;
    assert!(m.left <= message, "{case}: {} bytes were never freed", m.left - message);
    Decoded { error, peak: m.peak }
}

struct Case<'a> {
    file: &'a str,
    what: String,
}

impl std::fmt::Display for Case<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}, {}", self.file, self.what)
    }
}

#[test]
fn every_truncation_of_the_fixture_pickles_is_an_error_naming_a_byte() {
    // the HO-3D mini pickles all come from one generator: one in thirty of them is enough
    let corpus: Vec<_> = corpus()
        .into_iter()
        .enumerate()
        .filter(|(i, (f, _))| !f.starts_with("tests/fixtures/ho3d_mini/") || i % 30 == 0)
        .map(|(_, file)| file)
        .collect();
    let mut cases = 0;
    for (file, bytes) in &corpus {
        for (len, prefix) in truncations(bytes) {
            let case = Case { file, what: format!("first {len} bytes") };
            let e = decode(&case, prefix)
                .error
                .unwrap_or_else(|| panic!("{case}: a strict prefix decoded"));
            let named = if len == 0 {
                e.contains("empty")
            } else {
                e.contains("truncated") && e.contains("byte")
            };
            assert!(named, "{case}: {e}");
            cases += 1;
        }
    }
    report(&format!("pickle reader, every truncation of {} fixture pickles", corpus.len()), cases);
}

#[test]
fn every_bit_flip_of_two_pickles_decodes_or_fails_cleanly() {
    // protocol 2, as HO-3D ships, and protocol 5, the newest
    let names = ["arrays_p2_np2.pkl", "arrays_p5_np2.pkl"];
    let mut cases = 0;
    let (mut errors, mut peak_ratio) = (0, 0.0f64);
    for name in names {
        let file = format!("tests/fixtures/pickles/{name}");
        let bytes = std::fs::read(repo().join(&file)).unwrap();
        for (at, bit, flipped) in bit_flips(&bytes) {
            let d = decode(
                &Case { file: &file, what: format!("bit {bit} of byte {at} flipped") },
                &flipped,
            );
            errors += d.error.is_some() as usize;
            peak_ratio = peak_ratio.max(d.peak as f64 / bytes.len() as f64);
            cases += 1;
        }
    }
    assert!(
        errors > cases / 10,
        "only {errors} of {cases} bit flips were errors: is the reader checking anything?"
    );
    report(&format!("pickle reader, every bit flip of 2 pickles ({errors} errors, peak memory up to {peak_ratio:.0}x the file)"), cases);
}

#[test]
fn random_mutations_of_every_fixture_pickle_decode_or_fail_cleanly() {
    const PER_FILE: usize = 150;
    let corpus = corpus();
    let mut rng = rng(1);
    let mut cases = 0;
    for (file, bytes) in &corpus {
        for _ in 0..PER_FILE {
            let (what, mutated) = mutate(bytes, &mut rng);
            decode(&Case { file, what }, &mutated);
            cases += 1;
        }
    }
    report(
        &format!(
            "pickle reader, {PER_FILE} seeded random mutations of each of the {} fixture pickles",
            corpus.len()
        ),
        cases,
    );
}

/// A throw-away HO-3D layout with one frame, MC1/0000, rewritten for each case.
struct OneFrame {
    root: PathBuf,
    entry: ListEntry,
}

impl OneFrame {
    fn new() -> OneFrame {
        let root = std::env::temp_dir().join(format!("gpg_hostile_pickles_{}", std::process::id()));
        std::fs::create_dir_all(root.join("train/MC1/meta")).unwrap();
        OneFrame {
            root,
            entry: ListEntry { sequence: "MC1".into(), frame: "0000".into(), line: 1 },
        }
    }

    fn path(&self) -> PathBuf {
        self.root.join("train/MC1/meta/0000.pkl")
    }

    fn read(&self, bytes: &[u8]) -> Result<FrameContent, FrameError> {
        std::fs::write(self.path(), bytes).unwrap();
        read_frame(&self.root, &self.entry)
    }
}

impl Drop for OneFrame {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

#[test]
fn mutated_frames_read_through_the_ho3d_reader_are_frames_or_errors_naming_the_file() {
    let frame = OneFrame::new();
    let path = frame.path().display().to_string();
    let originals: Vec<(String, Vec<u8>)> = corpus()
        .into_iter()
        .filter(|(f, _)| f.starts_with("tests/fixtures/ho3d_mini/"))
        .step_by(10)
        .collect();
    let mut rng = rng(2);
    let (mut cases, mut frames) = (0, 0);
    for (file, bytes) in &originals {
        let mut inputs: Vec<(String, Vec<u8>)> = truncations(bytes)
            .step_by(40)
            .map(|(len, p)| (format!("first {len} bytes"), p.to_vec()))
            .collect();
        inputs.extend((0..30).map(|_| mutate(bytes, &mut rng)));
        for (what, mutated) in inputs {
            let case = Case { file, what };
            let parsed = pickle::parse(&mutated).map_err(|e| e.to_string());
            match no_panic_mut(&case, || frame.read(&mutated)) {
                Ok(_) => frames += 1,
                Err(e) => {
                    let msg = e.to_string();
                    assert!(msg.starts_with("MC1/0000: ") && msg.contains(&path), "{case}: {msg}");
                    if let Err(reason) = &parsed {
                        assert!(
                            matches!(e, FrameError::Pickle { .. }) && msg.contains(reason.as_str()),
                            "{case}: {msg}"
                        );
                    }
                }
            }
            cases += 1;
        }
    }
    assert!(frames > 0 && frames < cases, "{frames} of {cases} mutated frames were read");
    report(
        &format!(
            "HO-3D frame reader, truncations and mutations of 30 frames ({frames} still frames)"
        ),
        cases,
    );
}

/// A pickle of protocol 2 holding `body`, then STOP.
fn program(body: &[u8]) -> Vec<u8> {
    [&b"\x80\x02"[..], body, b"."].concat()
}

fn binunicode(text: &[u8]) -> Vec<u8> {
    [&[b'X'][..], &(text.len() as u32).to_le_bytes(), text].concat()
}

fn short_bytes(data: &[u8]) -> Vec<u8> {
    [&[b'C', data.len() as u8][..], data].concat()
}

fn put(i: u32) -> Vec<u8> {
    [&[b'r'][..], &i.to_le_bytes()].concat()
}

fn get(i: u32) -> Vec<u8> {
    [&[b'j'][..], &i.to_le_bytes()].concat()
}

/// Memo 0: `numpy.dtype('f8')`; memo 1: the `_frombuffer` global.
fn numpy_prelude() -> Vec<u8> {
    [
        &b"cnumpy\ndtype\n"[..],
        &binunicode(b"f8"),
        b"\x85R",
        &put(0),
        b"0cnumpy._core.numeric\n_frombuffer\n",
        &put(1),
        b"0",
    ]
    .concat()
}

/// `n` calls of `_frombuffer(buffer, dtype, shape, 'C')` with every argument fetched from the memo
/// (memo 2 the buffer, 3 the shape), each result left on the stack.
fn frombuffer_calls(buffer: &[u8], shape: &[u8], n: usize) -> Vec<u8> {
    let mut p = numpy_prelude();
    p.extend([&[b'B'][..], &(buffer.len() as u32).to_le_bytes(), buffer].concat());
    p.extend(put(2));
    p.push(b'0');
    p.extend(shape);
    p.extend(put(3));
    p.push(b'0');
    let call =
        [get(1), vec![b'('], get(2), get(0), get(3), binunicode(b"C"), vec![b't', b'R']].concat();
    for _ in 0..n {
        p.extend(&call);
    }
    program(&p)
}

/// A list of `n` ints 1, as BININT1 opcodes.
fn list_of_ones(n: usize) -> Vec<u8> {
    let mut p = b"(".to_vec();
    p.extend(std::iter::repeat_n(*b"K\x01", n).flatten());
    p.push(b'l');
    p
}

/// Crafted pickles, each a few hundred kilobytes at most, that ask for gigabytes, hours or a
/// stack overflow from a reader that trusts them; with the error each must give.
fn crafted() -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let mut cases = Vec::new();
    for (name, op, width) in [
        ("BINUNICODE8 of length 2^62", 0x8d, 8),
        ("BINBYTES8 of length 2^64-1", 0x8e, 8),
        ("BYTEARRAY8 of length 2^63", 0x96, 8),
        ("BINUNICODE of length 2^32-1", b'X', 4),
        ("BINBYTES of length 2^32-1", b'B', 4),
        ("BINSTRING of length 2^31-1", b'T', 4),
        ("LONG4 of length 2^31-1", 0x8b, 4),
    ] {
        let len: u64 = match (op, width) {
            (0x8d, _) => 1 << 62,
            (0x96, _) => 1 << 63,
            (b'T' | 0x8b, _) => i32::MAX as u64,
            (_, 4) => u32::MAX as u64,
            _ => u64::MAX,
        };
        cases.push((
            name,
            program(&[&[op][..], &len.to_le_bytes()[..width]].concat()),
            "truncated",
        ));
    }
    // a million nested tuples or lists: freeing them recursively would overflow the stack
    cases.push((
        "a million nested 1-tuples",
        program(&[&b"N"[..], &vec![0x85; 1_000_000]].concat()),
        "nested deeper",
    ));
    let nested_lists = [vec![b']'; 300_000], vec![b'a'; 299_999]].concat();
    cases.push(("300 000 nested lists", program(&nested_lists), "nested deeper"));
    // one 64 KiB buffer turned into an array 20 000 times: 1.3 GB of copies from 650 kB
    let shape = [&b"J"[..], &8192i32.to_le_bytes(), b"\x85"].concat();
    cases.push((
        "a buffer made into 20 000 arrays",
        frombuffer_calls(&[0; 1 << 16], &shape, 20_000),
        "expands",
    ));
    // one shape of 100 000 dimensions given to 20 000 arrays: 16 GB of shapes from 780 kB
    cases.push((
        "a 100 000-dimension shape given to 20 000 arrays",
        frombuffer_calls(&[0; 8], &list_of_ones(100_000), 20_000),
        "expands",
    ));
    // one array of 100 000 dimensions repeated 100 000 times in a list: 80 GB of copies
    let mut p = frombuffer_calls(&[0; 8], &list_of_ones(100_000), 1);
    p.truncate(p.len() - 1);
    p.extend(put(4));
    p.extend(b"0(");
    p.extend(std::iter::repeat_n(get(4), 100_000).flatten());
    p.extend(b"l.");
    cases.push(("a 100 000-dimension array repeated 100 000 times", p, "expands"));
    // set(list) 40 000 times over a list of 40 000 ints: 38 GB of copied items
    let mut p =
        [&b"cbuiltins\nset\n"[..], &put(0), b"0", &list_of_ones(40_000), &put(1), b"0"].concat();
    p.extend(std::iter::repeat_n([get(0), get(1), vec![0x85, b'R']].concat(), 40_000).flatten());
    cases.push(("set() of one list 40 000 times", program(&p), ""));
    // bytearray(list) 40 000 times over a list of 40 000 ints: 1.6 GB of bytes
    let mut p =
        [&b"cbuiltins\nbytearray\n"[..], &put(0), b"0", &list_of_ones(40_000), &put(1), b"0"]
            .concat();
    p.extend(std::iter::repeat_n([get(0), get(1), vec![0x85, b'R']].concat(), 40_000).flatten());
    cases.push(("bytearray() of one list 40 000 times", program(&p), "expands"));
    // a 100 kB module name made into 40 000 globals, and into 40 000 instances: 4 GB each
    let long = vec![b'm'; 100_000];
    let mut p = [binunicode(&long), put(0), b"0".to_vec(), binunicode(b"C"), put(1), b"0".to_vec()]
        .concat();
    p.extend(std::iter::repeat_n([get(0), get(1), vec![0x93]].concat(), 40_000).flatten());
    cases.push(("a 100 kB module name in 40 000 globals", program(&p), "expands"));
    let mut p = [binunicode(&long), binunicode(b"C"), vec![0x93], put(0), b"0".to_vec()].concat();
    p.extend(std::iter::repeat_n([get(0), vec![b')', 0x81]].concat(), 40_000).flatten());
    cases.push(("a 100 kB class name in 40 000 instances", program(&p), "expands"));
    // a 100 kB dtype code ('f', zeros, '8') parsed 40 000 times: 4 GB of text walked over
    let code = [&b"f"[..], &vec![b'0'; 100_000], b"8"].concat();
    let mut p =
        [&b"cnumpy\ndtype\n"[..], &put(0), b"0", &binunicode(&code), &put(1), b"0"].concat();
    p.extend(
        std::iter::repeat_n([get(0), get(1), vec![0x85, b'R', b'0']].concat(), 40_000).flatten(),
    );
    p.extend(b"N");
    cases.push(("a 100 kB dtype code parsed 40 000 times", program(&p), "expands"));
    // a latin-1 text encoded 40 000 times
    let mut p =
        [&b"c_codecs\nencode\n"[..], &put(0), b"0", &binunicode(&long), &put(1), b"0"].concat();
    p.extend(
        std::iter::repeat_n(
            [get(0), get(1), binunicode(b"latin1"), vec![0x86, b'R']].concat(),
            40_000,
        )
        .flatten(),
    );
    cases.push(("a 100 kB text encoded 40 000 times", program(&p), "expands"));
    // lists and dicts that hold themselves
    cases.push(("a list holding itself", program(b"]q\x00h\x00a"), "nested deeper"));
    cases.push(("a dict holding itself", program(b"}q\x00h\x00h\x00s"), "nested deeper"));
    cases.push(("a list holding itself, dropped", program(b"]q\x002a0N"), ""));
    cases.push(("a short buffer of data", program(&short_bytes(b"abc")), ""));
    cases
}

#[test]
fn crafted_pickles_asking_for_far_more_than_their_size_are_refused_within_a_bound() {
    // the reader's lazily made statics are made before anything is metered
    let _ = pickle::parse(&program(b"N"));
    let cases = crafted();
    for (name, bytes, expected) in &cases {
        let d = decode(name, bytes);
        match (&d.error, *expected) {
            (None, "") => {}
            (Some(e), want) if !want.is_empty() && e.contains(want) => {}
            (got, want) => panic!("{name}: expected {want:?}, got {got:?}"),
        }
    }
    report(
        "pickle reader, crafted pickles asking for gigabytes, hours or a stack overflow",
        cases.len(),
    );
}
