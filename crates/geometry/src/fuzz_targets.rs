//! Fuzzing entry points and tools, shared by the bounded stable tests (`cargo test`) and the
//! libFuzzer targets under `fuzz/` so both check exactly the same properties.
//!
//! A target takes untrusted bytes, decodes them, and panics only when a property fails: a
//! decoder must return a typed error or a value that keeps its documented invariants. The
//! [`Mutator`], [`run`] and [`CappedAlloc`] drive the stable tests: deterministic mutation of a
//! seed corpus with a fixed-seed ChaCha RNG, and a global allocator that flags any single
//! allocation larger than a bound derived from the input's size (an allocation sized by an
//! untrusted length field before it was checked).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::GeometryError;
use crate::io::{PointCloudData, decode_npy, decode_npy_f32, read_npy, read_pcd, read_ply};

/// Properties of a decoded cloud: finite points only, normals (when any) one per point.
fn check_cloud(what: &str, c: &PointCloudData) {
    if let Some(i) = c.points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        panic!("{what}: point {i} is not finite: {:?}", c.points[i]);
    }
    if let Some(n) = &c.normals {
        assert_eq!(n.len(), c.points.len(), "{what}: normals and points disagree in count");
    }
}

/// A reader's error must be one of the parse kinds, never an internal one.
fn check_error(what: &str, e: &GeometryError) {
    assert!(matches!(e, GeometryError::Parse { .. } | GeometryError::CountExceedsData { .. }), "{what}: unexpected error kind {e:?}");
    assert!(!e.to_string().is_empty());
}

fn check_read(what: &str, r: crate::Result<PointCloudData>) {
    match r {
        Ok(c) => check_cloud(what, &c),
        Err(e) => check_error(what, &e),
    }
}

/// PLY bytes through `read_ply`.
pub fn ply(data: &[u8]) {
    check_read("PLY", read_ply(data));
}

/// PCD bytes (ascii, binary, binary_compressed) through `read_pcd`.
pub fn pcd(data: &[u8]) {
    check_read("PCD", read_pcd(data));
}

/// NPY bytes through `read_npy` and the typed decoders the dataset files use.
pub fn npy(data: &[u8]) {
    check_read("NPY", read_npy(data));
    fn typed<T: crate::io::NpyElement>(data: &[u8]) {
        match decode_npy::<T>(data) {
            Ok((shape, values)) => {
                let count = shape.iter().try_fold(1u64, |a, &d| a.checked_mul(d));
                assert_eq!(count, Some(values.len() as u64), "NPY: shape {shape:?} but {} values", values.len());
            }
            Err(e) => check_error("NPY", &e),
        }
    }
    typed::<u8>(data);
    typed::<u16>(data);
    typed::<u32>(data);
    typed::<u64>(data);
    typed::<i32>(data);
    typed::<i64>(data);
    typed::<f64>(data);
    match decode_npy_f32(data) {
        Ok((shape, values)) => {
            assert_eq!(shape.iter().try_fold(1u64, |a, &d| a.checked_mul(d)), Some(values.len() as u64));
        }
        Err(e) => check_error("NPY", &e),
    }
}

/// Numeric values that break careless code: zero, ±1, the extremes of each width, NaN, the
/// infinities, a subnormal and a huge finite float.
const EDGE_U64: [u64; 12] = [0, 1, u64::MAX, 0x7f, 0x80, 0xff, 0x7fff, 0xffff, 0x7fff_ffff, 0xffff_ffff, 1 << 40, i64::MAX as u64];
const EDGE_F32: [f32; 8] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, -f32::MAX, 1e-45, 1e30, -0.0];
const EDGE_F64: [f64; 6] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::MAX, 1e300, -1e300];
/// The same as text, for ascii headers and bodies (counts, sizes, coordinates).
const EDGE_TEXT: [&str; 16] = [
    "0",
    "-1",
    "1",
    "255",
    "65536",
    "4294967295",
    "4294967296",
    "1099511627776",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "1e39",
    "nan",
    "inf",
    "-inf",
    "3.4e38",
];

/// Deterministic mutations of byte strings, driven by a seeded ChaCha8 RNG (specified
/// bit-for-bit, so a seed reproduces on every platform).
pub struct Mutator {
    rng: ChaCha8Rng,
}

impl Mutator {
    pub fn new(seed: u64) -> Self {
        Mutator { rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// `n` random bytes (seeds of the structured targets).
    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.rng.random()).collect()
    }

    /// One to four mutations of `input`; `others` is the corpus to splice from. The result
    /// is at most `max_len` bytes.
    pub fn mutate(&mut self, input: &[u8], others: &[Vec<u8>], max_len: usize) -> Vec<u8> {
        let mut out = input.to_vec();
        let rounds = self.rng.random_range(1..=4);
        for _ in 0..rounds {
            self.once(&mut out, others);
        }
        out.truncate(max_len);
        out
    }

    fn pos(&mut self, len: usize) -> usize {
        if len == 0 { 0 } else { self.rng.random_range(0..len) }
    }

    fn once(&mut self, out: &mut Vec<u8>, others: &[Vec<u8>]) {
        let len = out.len();
        match self.rng.random_range(0..10) {
            // Bit flip.
            0 | 1 if len > 0 => {
                let i = self.pos(len);
                out[i] ^= 1 << self.rng.random_range(0..8);
            }
            // A random byte.
            2 if len > 0 => {
                let i = self.pos(len);
                out[i] = self.rng.random();
            }
            // Insertion of a few random bytes.
            3 => {
                let i = self.pos(len + 1);
                let n = self.rng.random_range(1..=8);
                let bytes: Vec<u8> = (0..n).map(|_| self.rng.random()).collect();
                out.splice(i..i, bytes);
            }
            // Deletion of a range.
            4 if len > 0 => {
                let i = self.pos(len);
                let n = self.rng.random_range(1..=(len - i).min(64));
                out.drain(i..i + n);
            }
            // Truncation.
            5 => {
                let n = self.pos(len + 1);
                out.truncate(n);
            }
            // Splice: a prefix of this input, a suffix of another.
            6 if !others.is_empty() => {
                let other = &others[self.pos(others.len())];
                let (a, b) = (self.pos(len + 1), self.pos(other.len() + 1));
                out.truncate(a);
                out.extend_from_slice(&other[b..]);
            }
            // A binary numeric edge value (length fields, counts, floats), either byte order.
            7 if len > 0 => {
                let bytes: Vec<u8> = match self.rng.random_range(0..3) {
                    0 => {
                        let v = EDGE_U64[self.pos(EDGE_U64.len())];
                        let width = [1usize, 2, 4, 8][self.pos(4)];
                        let le = v.to_le_bytes()[..width].to_vec();
                        if self.rng.random() { le } else { le.into_iter().rev().collect() }
                    }
                    1 => EDGE_F32[self.pos(EDGE_F32.len())].to_le_bytes().to_vec(),
                    _ => EDGE_F64[self.pos(EDGE_F64.len())].to_le_bytes().to_vec(),
                };
                let i = self.pos(len);
                let end = (i + bytes.len()).min(len);
                out[i..end].copy_from_slice(&bytes[..end - i]);
            }
            // A textual number (ascii headers and bodies) replaced by an edge value.
            8 => {
                let digits: Vec<usize> = (0..len).filter(|&i| out[i].is_ascii_digit()).collect();
                if digits.is_empty() {
                    return;
                }
                let start = digits[self.pos(digits.len())];
                let mut end = start;
                while end < len && (out[end].is_ascii_digit() || out[end] == b'.') {
                    end += 1;
                }
                let text = EDGE_TEXT[self.pos(EDGE_TEXT.len())];
                out.splice(start..end, text.bytes());
            }
            // Repetition of a chunk (runs of rows, repeated header lines).
            _ if len > 0 => {
                let i = self.pos(len);
                let n = self.rng.random_range(1..=(len - i).min(256));
                let chunk = out[i..i + n].to_vec();
                let at = self.pos(len + 1);
                out.splice(at..at, chunk);
            }
            _ => {}
        }
    }
}

thread_local! {
    /// Largest single allocation allowed on this thread now; `usize::MAX` when unchecked.
    static ALLOC_LIMIT: Cell<usize> = const { Cell::new(usize::MAX) };
    /// Largest allocation over the limit seen while the limit was set (0: none).
    static ALLOC_OVER: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, noting any single allocation over the current thread's limit
/// ([`with_alloc_limit`]). A test binary installs it with `#[global_allocator]`.
pub struct CappedAlloc;

impl CappedAlloc {
    fn note(size: usize) {
        // `try_with`: the thread-locals may be gone while a thread exits.
        let _ = ALLOC_LIMIT.try_with(|limit| {
            if size > limit.get() {
                let _ = ALLOC_OVER.try_with(|over| over.set(over.get().max(size)));
            }
        });
    }
}

// SAFETY: every call is forwarded unchanged to `System`; the bookkeeping only reads and writes
// const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for CappedAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        Self::note(layout.size());
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        Self::note(layout.size());
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        Self::note(new_size);
        // SAFETY: forwarded with the caller's pointer, layout and size.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded with the caller's pointer and layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Runs `f` with single allocations on this thread limited to `limit` bytes; returns the
/// largest allocation over it, if any. Only effective in a binary whose global allocator is
/// [`CappedAlloc`].
pub fn with_alloc_limit(limit: usize, f: impl FnOnce()) -> Option<usize> {
    ALLOC_OVER.with(|o| o.set(0));
    let previous = ALLOC_LIMIT.with(|l| l.replace(limit));
    f();
    ALLOC_LIMIT.with(|l| l.set(previous));
    let over = ALLOC_OVER.with(|o| o.replace(0));
    (over > 0).then_some(over)
}

/// `fuzz/corpus/<target>` of the workspace: a target's seeds and regression inputs. Panics when
/// the corpus root is missing, so a wrong path cannot silently skip every regression input.
pub fn corpus_dir(target: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
    assert!(root.is_dir(), "the fuzz corpus root {} is missing", root.display());
    root.join(target)
}

/// Writes `seeds` as `fuzz/corpus/<target>/seed-<i>` for libFuzzer (the test suites'
/// ignored `write_seed_corpus` tests, run by hand).
pub fn write_seed_corpus(target: &str, seeds: &[Vec<u8>]) -> std::io::Result<()> {
    let dir = corpus_dir(target);
    std::fs::create_dir_all(&dir)?;
    for (i, s) in seeds.iter().enumerate() {
        std::fs::write(dir.join(format!("seed-{i}")), s)?;
    }
    Ok(())
}

/// The seed corpus of a target: every file in `dir` (sorted, so runs are reproducible), then
/// `generated`.
pub fn load_corpus(dir: &Path, generated: Vec<Vec<u8>>) -> Vec<Vec<u8>> {
    let mut files: Vec<_> = std::fs::read_dir(dir).map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect()).unwrap_or_default();
    files.sort();
    let mut corpus: Vec<Vec<u8>> = files.iter().filter(|p| p.is_file()).filter_map(|p| std::fs::read(p).ok()).collect();
    corpus.extend(generated);
    corpus
}

/// Longest one input of a stable fuzz run may take before the run fails as a hang (debug
/// builds on a loaded 2-core machine included); `MULTIGRASP_FUZZ_CASE_TIMEOUT_S` overrides it.
pub const CASE_TIMEOUT: Duration = Duration::from_secs(20);

/// The per-input time limit: [`CASE_TIMEOUT`] unless `MULTIGRASP_FUZZ_CASE_TIMEOUT_S` says
/// otherwise.
pub fn case_timeout() -> Duration {
    std::env::var("MULTIGRASP_FUZZ_CASE_TIMEOUT_S")
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(CASE_TIMEOUT, Duration::from_secs_f64)
}

/// Settings of one bounded stable fuzz run.
#[derive(Clone, Copy, Debug)]
pub struct Run {
    /// Mutated cases (the corpus entries themselves run first, unmutated).
    pub iterations: usize,
    pub seed: u64,
    /// Longest mutated input.
    pub max_len: usize,
    /// A single allocation may be at most `alloc_per_byte × input length + alloc_slack`
    /// bytes; `None` skips the check (targets that build large fixed state).
    pub alloc_per_byte: Option<usize>,
    pub alloc_slack: usize,
    /// Longest one input may take: the hang watchdog of [`run`].
    pub case_timeout: Duration,
}

impl Run {
    pub fn new(iterations: usize, seed: u64) -> Self {
        Run { iterations, seed, max_len: 1 << 16, alloc_per_byte: Some(32), alloc_slack: 1 << 20, case_timeout: case_timeout() }
    }
}

/// What the fuzz worker of [`run`] tells the watchdog.
enum Progress {
    /// Case `index` starts with this input.
    Case { index: usize, input: Vec<u8> },
    /// The run ended: `Err` with the failure's report.
    Done(Result<(), String>),
}

/// Writes a failing input where the report says, for adding it to the corpus.
fn save_input(name: &str, index: usize, input: &[u8]) -> PathBuf {
    let path = std::env::temp_dir().join(format!("multigrasp-fuzz-{name}-case-{index}.bin"));
    let _ = std::fs::write(&path, input);
    path
}

fn report(name: &str, index: usize, seed: u64, input: &[u8], failure: &str) -> String {
    let path = save_input(name, index, input);
    let preview: String = input.iter().take(96).map(|b| format!("{b:02x}")).collect();
    format!(
        "{name}: case {index} (run seed {seed:#x}) failed: {failure}\ninput ({} bytes) written to {}\nfirst bytes: {preview}",
        input.len(),
        path.display()
    )
}

/// Feeds the corpus, then `run.iterations` deterministic mutations of it, to `target`. A panic
/// or an allocation over the bound fails with the case's index and the input written to the
/// temporary directory, so it can be added to the corpus as a regression case.
///
/// The hang watchdog: the cases run on a worker thread that reports each one as it starts; a
/// case that takes longer than `run.case_timeout` fails the run at once, naming the case, the
/// run's seed and the input's size (the input is written out too). The stuck worker is left
/// behind, detached: a test cannot stop a thread, and the test binary exits without it.
pub fn run<F>(name: &str, corpus: &[Vec<u8>], run: Run, target: F)
where
    F: FnMut(&[u8]) + Send + 'static,
{
    assert!(!corpus.is_empty(), "{name}: empty seed corpus");
    let (tx, rx) = std::sync::mpsc::channel::<Progress>();
    let (worker_name, corpus) = (name.to_string(), corpus.to_vec());
    let worker = std::thread::Builder::new()
        .name(format!("fuzz-{name}"))
        .spawn(move || {
            let outcome = run_cases(&worker_name, &corpus, run, target, |index, input| {
                let _ = tx.send(Progress::Case { index, input: input.to_vec() });
            });
            let _ = tx.send(Progress::Done(outcome));
        })
        .unwrap_or_else(|e| panic!("{name}: cannot start the fuzz worker: {e}"));
    let mut current: Option<(usize, Vec<u8>)> = None;
    loop {
        match rx.recv_timeout(run.case_timeout) {
            Ok(Progress::Case { index, input }) => current = Some((index, input)),
            Ok(Progress::Done(outcome)) => {
                let _ = worker.join();
                if let Err(report) = outcome {
                    panic!("{report}");
                }
                return;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                let (index, input) = current.unwrap_or_default();
                let failure = format!("hang: one input took longer than {:?} (the case timeout)", run.case_timeout);
                panic!("{}", report(name, index, run.seed, &input, &failure));
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                let _ = worker.join();
                panic!("{name}: the fuzz worker ended without a result");
            }
        }
    }
}

/// The cases of [`run`], on the worker thread; `started` is called before each.
fn run_cases(
    name: &str,
    corpus: &[Vec<u8>],
    run: Run,
    mut target: impl FnMut(&[u8]),
    mut started: impl FnMut(usize, &[u8]),
) -> Result<(), String> {
    let mut m = Mutator::new(run.seed);
    for i in 0..corpus.len() + run.iterations {
        let input = if i < corpus.len() {
            corpus[i].clone()
        } else {
            let base = &corpus[m.pos(corpus.len())];
            m.mutate(base, corpus, run.max_len)
        };
        started(i, &input);
        let limit = run.alloc_per_byte.map_or(usize::MAX, |k| input.len().saturating_mul(k).saturating_add(run.alloc_slack));
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| with_alloc_limit(limit, || target(&input))));
        let failure = match outcome {
            Ok(None) => continue,
            Ok(Some(bytes)) => format!("allocated {bytes} bytes at once for a {}-byte input (limit {limit})", input.len()),
            Err(p) => p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "panic".into()),
        };
        return Err(report(name, i, run.seed, &input, &failure));
    }
    Ok(())
}

/// LZF data on its own (the body of a `binary_compressed` PCD): the first four bytes are the
/// uncompressed size (little-endian u32), the rest the compressed stream. Decompression must
/// give exactly that many bytes or `None`, and allocate nothing the input cannot expand to.
pub fn pcd_lzf(data: &[u8]) {
    let Some((size, body)) = data.split_first_chunk::<4>() else { return };
    let out_len = u32::from_le_bytes(*size) as usize;
    if let Some(out) = crate::io::lzf_decompress(body, out_len) {
        assert_eq!(out.len(), out_len, "LZF: {} bytes out, {out_len} announced", out.len());
        assert!(out_len <= body.len() * crate::io::LZF_MAX_EXPANSION, "LZF: {out_len} bytes from {} compressed", body.len());
    }
    // The same bytes as literal runs (the simplest valid LZF) decompress to themselves.
    let literals: Vec<u8> = body.chunks(32).flat_map(|c| std::iter::once(c.len() as u8 - 1).chain(c.iter().copied())).collect();
    assert_eq!(crate::io::lzf_decompress(&literals, body.len()).as_deref(), Some(body), "LZF: literal runs do not round-trip");
}

/// Seed inputs of the point-cloud readers: small valid files of every encoding.
pub mod seeds {
    use crate::io::{encode_npy, write_ply};

    const POINTS: [[f32; 3]; 4] = [[0.1, -0.2, 0.5], [0.0, 0.0, 0.6], [-0.05, 0.1, 0.55], [0.2, 0.2, 0.7]];

    pub fn ply() -> Vec<Vec<u8>> {
        let normals = [[0.0, 0.0, 1.0]; 4];
        let mut ascii = String::from(
            "ply\nformat ascii 1.0\ncomment seed\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
        );
        for p in POINTS {
            ascii.push_str(&format!("{} {} {} 200\n", p[0], p[1], p[2]));
        }
        ascii.push_str("3 0 1 2\n");
        let mut be = b"ply\nformat binary_big_endian 1.0\nelement face 1\nproperty list uchar int vertex_indices\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nend_header\n".to_vec();
        be.push(2);
        be.extend_from_slice(&0i32.to_be_bytes());
        be.extend_from_slice(&1i32.to_be_bytes());
        for v in [0.1f64, 0.2, 0.5, -0.1, 0.0, 0.6] {
            be.extend_from_slice(&v.to_be_bytes());
        }
        let plain = write_ply(&POINTS, None).unwrap_or_default();
        let with_normals = write_ply(&POINTS, Some(&normals)).unwrap_or_default();
        vec![ascii.into_bytes(), be, plain, with_normals]
    }

    pub fn pcd() -> Vec<Vec<u8>> {
        let header = |data: &str, n: usize| {
            format!(
                "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
            )
        };
        let mut ascii = header("ascii", POINTS.len());
        for p in POINTS {
            ascii.push_str(&format!("{} {} {} 7\n", p[0], p[1], p[2]));
        }
        let mut binary = header("binary", POINTS.len()).into_bytes();
        for p in POINTS {
            for v in p {
                binary.extend_from_slice(&v.to_le_bytes());
            }
            binary.extend_from_slice(&7u32.to_le_bytes());
        }
        // binary_compressed: the columns (x…, y…, z…, rgb…) as one LZF literal run and a back
        // reference repeating the last 8 bytes.
        let mut raw = Vec::new();
        for axis in 0..3 {
            for p in &POINTS[..2] {
                raw.extend_from_slice(&p[axis].to_le_bytes());
            }
        }
        let mut lzf = vec![(raw.len() - 1) as u8];
        lzf.extend_from_slice(&raw);
        lzf.extend_from_slice(&[6 << 5, 7]);
        let mut compressed = header("binary_compressed", 2).into_bytes();
        compressed.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        compressed.extend_from_slice(&((raw.len() + 8) as u32).to_le_bytes());
        compressed.extend_from_slice(&lzf);
        let organised = "VERSION 0.7\nFIELDS x y z normal_x normal_y normal_z\nSIZE 8 8 8 4 4 4\nTYPE F F F F F F\nWIDTH 2\nHEIGHT 1\nDATA ascii\n0.1 0.2 0.5 0 0 1\nnan nan nan 0 0 1\n";
        vec![ascii.into_bytes(), binary, compressed, organised.as_bytes().to_vec()]
    }

    /// LZF streams with their uncompressed size in front ([`super::pcd_lzf`]): literals, a
    /// short back reference, the longest one (264 bytes from 3), and an empty stream.
    pub fn pcd_lzf() -> Vec<Vec<u8>> {
        let with_size = |size: u32, body: &[u8]| [size.to_le_bytes().as_slice(), body].concat();
        let raw: Vec<u8> = POINTS.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        vec![
            with_size(32, &[&[31u8][..], &raw[..32]].concat()),
            with_size(40, &[&[31u8][..], &raw[..32], &[6 << 5, 7]].concat()),
            with_size(265, &[0x00, b'a', 0xE0, 0xFF, 0x00]),
            with_size(0, &[]),
        ]
    }

    pub fn npy() -> Vec<Vec<u8>> {
        let flat: Vec<f32> = POINTS.iter().flatten().copied().collect();
        let f64s: Vec<f64> = flat.iter().map(|&v| v as f64).collect();
        let mut fortran = encode_npy(&[4, 3], &f64s).unwrap_or_default();
        // The same header in Fortran order (the dict's length is unchanged).
        if let Some(at) = fortran.windows(5).position(|w| w == b"False") {
            fortran.splice(at..at + 5, *b"True ");
        }
        vec![
            encode_npy(&[4, 3], &flat).unwrap_or_default(),
            encode_npy(&[2, 2, 3], &flat).unwrap_or_default(),
            fortran,
            encode_npy(&[6], &[1u16, 2, 3, 4, 5, 6]).unwrap_or_default(),
            encode_npy(&[2, 2], &[1i64, -2, 3, -4]).unwrap_or_default(),
            encode_npy::<u8>(&[0, 3], &[]).unwrap_or_default(),
        ]
    }
}
