//! Shared helpers for the integration tests.

use std::path::{Path, PathBuf};
use std::process::Output;

/// The project root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared/data/<rel>`, the read-only reference data beside the project.
pub fn shared(rel: &str) -> PathBuf {
    let p = root().join("../shared/data").join(rel);
    assert!(p.exists(), "reference data missing: {}", p.display());
    p
}

/// The model shipped in `samples/`, as [`sample`] takes it.
pub const SHIPPED_MODEL: &str = "models/opal-small-towns";

/// `samples/<rel>`.
pub fn sample(rel: &str) -> PathBuf {
    let p = root().join("samples").join(rel);
    assert!(p.exists(), "sample missing: {}", p.display());
    p
}

/// This test process's scratch root, `target/test-scratch/run-PID`: test binaries running side by
/// side never share a folder. The roots of earlier runs whose process is gone are removed the
/// first time.
fn scratch_root() -> &'static Path {
    static ROOT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    ROOT.get_or_init(|| {
        let base = root().join("target/test-scratch");
        for e in std::fs::read_dir(&base).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let gone = name
                .strip_prefix("run-")
                .and_then(|pid| pid.parse::<u32>().ok())
                .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists());
            if gone || !name.starts_with("run-") {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
        base.join(format!("run-{}", std::process::id()))
    })
}

/// A fresh empty scratch folder of this test process, unique to `name`.
pub fn scratch(name: &str) -> PathBuf {
    let dir = scratch_root().join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Read a JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Decode a PNG into planar `[3, H, W]`.
pub fn png_chw(path: &Path) -> (usize, usize, Vec<u8>) {
    let (w, h, hwc) = opal::util::output::read_rgb_png(path).unwrap();
    let plane = w * h;
    let mut chw = vec![0u8; 3 * plane];
    for (i, px) in hwc.chunks_exact(3).enumerate() {
        for c in 0..3 {
            chw[c * plane + i] = px[c];
        }
    }
    (w, h, chw)
}

/// Differing pixels per channel of two planar rasters of equal size.
pub fn diff_per_channel(a: &[u8], b: &[u8]) -> [usize; 3] {
    assert_eq!(a.len(), b.len());
    let plane = a.len() / 3;
    let mut d = [0; 3];
    for c in 0..3 {
        d[c] = a[c * plane..(c + 1) * plane].iter().zip(&b[c * plane..(c + 1) * plane]).filter(|(x, y)| x != y).count();
    }
    d
}

/// Read a little-endian binary fixture of `T` values.
pub fn read_le<T: Copy, const N: usize>(path: &Path, from: fn([u8; N]) -> T) -> Vec<T> {
    std::fs::read(path).unwrap().chunks_exact(N).map(|c| from(c.try_into().unwrap())).collect()
}

/// One tensor of a safetensors file: (dtype, shape, raw little-endian bytes).
pub fn safetensor(path: &Path, name: &str) -> (String, Vec<usize>, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let t = &header[name];
    let off: Vec<usize> = t["data_offsets"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    let shape = t["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    (t["dtype"].as_str().unwrap().to_string(), shape, bytes[8 + n + off[0]..8 + n + off[1]].to_vec())
}

/// The Python of the interop tests: `OPAL_PYTHON` (set by `make test`) or `.venv/bin/python`.
pub fn python() -> PathBuf {
    let p = std::env::var_os("OPAL_PYTHON").map(PathBuf::from).unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(p.exists(), "no Python with pyarrow at {}: run the tests with `make test`", p.display());
    p
}

/// A finished run of one of the project's binaries: its command line, what it printed, and the
/// folder it wrote (its `--out`), all shown when an assertion on it fails.
pub struct Ran {
    pub command: String,
    pub output: Output,
    pub out_dir: Option<PathBuf>,
}

impl std::ops::Deref for Ran {
    type Target = Output;

    fn deref(&self) -> &Output {
        &self.output
    }
}

impl Ran {
    /// The command, its exit status, stdout, stderr and the files of its output folder.
    pub fn context(&self) -> String {
        let mut listing = String::new();
        if let Some(dir) = &self.out_dir {
            let mut stack = vec![dir.clone()];
            while let Some(d) = stack.pop() {
                for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                    let p = e.path();
                    let size = e.metadata().map(|m| m.len()).unwrap_or(0);
                    listing += &format!("  {} ({size} B)\n", p.display());
                    if p.is_dir() {
                        stack.push(p);
                    }
                }
            }
        }
        format!(
            "command: {}\nexit: {}\nstdout:\n{}\nstderr:\n{}\nfiles of {}:\n{listing}",
            self.command,
            self.status,
            String::from_utf8_lossy(&self.stdout),
            String::from_utf8_lossy(&self.stderr),
            self.out_dir.as_ref().map_or("-".into(), |d| d.display().to_string()),
        )
    }

    /// Its stderr as text.
    pub fn stderr_text(&self) -> String {
        String::from_utf8_lossy(&self.stderr).into_owned()
    }
}

/// Run the binary `exe` with `args`.
pub fn run(exe: &str, args: &[&str]) -> Ran {
    run_with_env(exe, &[], args)
}

/// Run `exe` with `args` and the environment variables `env` added.
pub fn run_with_env(exe: &str, env: &[(&str, &str)], args: &[&str]) -> Ran {
    run_in(None, exe, env, args)
}

/// Run `exe` with `args` and the environment variables `env` added, in the folder `cwd` (this
/// one's if none).
pub fn run_in(cwd: Option<&Path>, exe: &str, env: &[(&str, &str)], args: &[&str]) -> Ran {
    let mut command = std::process::Command::new(exe);
    if let Some(d) = cwd {
        command.current_dir(d);
    }
    let output = command.envs(env.iter().copied()).args(args).output().unwrap();
    let out_dir = args.iter().position(|a| *a == "--out").and_then(|i| args.get(i + 1)).map(PathBuf::from);
    let name = Path::new(exe).file_name().unwrap().to_string_lossy().into_owned();
    let env: String = env.iter().map(|(k, v)| format!(" [{k}={v}]")).collect();
    let out_dir = out_dir.map(|d| cwd.map_or(d.clone(), |c| c.join(&d)));
    let cwd = cwd.map(|d| format!(" (in {})", d.display())).unwrap_or_default();
    Ran { command: format!("{name} {}{env}{cwd}", args.join(" ")), output, out_dir }
}

/// Run `opal-build` with `args`.
pub fn opal_build(args: &[&str]) -> Ran {
    run(env!("CARGO_BIN_EXE_opal-build"), args)
}

/// Run `opal-train` with `args`.
#[cfg(feature = "train")]
pub fn opal_train(args: &[&str]) -> Ran {
    run(env!("CARGO_BIN_EXE_opal-train"), args)
}

/// Assert a failed run whose stderr starts with `<binary>: error: ` and holds every needle.
#[cfg_attr(not(feature = "train"), allow(dead_code))]
pub fn fails_with(ran: Ran, needles: &[&str]) {
    let err = ran.stderr_text();
    let bin = ran.command.split(' ').next().unwrap_or_default().to_string();
    assert!(!ran.status.success(), "expected a failure\n{}", ran.context());
    assert!(err.starts_with(&format!("{bin}: error: ")), "{}", ran.context());
    for n in needles {
        assert!(err.contains(n), "{n:?} not in the error\n{}", ran.context());
    }
    // a cause printed both in its error's message and as its source reads twice
    let parts: Vec<&str> = err.trim_end().split(": ").collect();
    assert!(parts.windows(2).all(|w| w[0] != w[1]), "a repeated clause in the error\n{}", ran.context());
}

/// Run `opal-build shards` on tile databases and the KITTI-layout scans under `scans`
/// (sequence 00) with `trajectory`; `extra` flags go last.
pub fn opal_build_shards(dbs: &[&Path], scans: &Path, trajectory: &Path, out: &Path, extra: &[&str]) -> Ran {
    let path = |p: &Path| p.to_str().unwrap().to_string();
    let mut args = vec!["shards".to_string()];
    for db in dbs {
        args.extend(["--tiles".into(), path(db)]);
    }
    args.extend(["--scans".into(), path(scans), "--sequences".into(), "00".into()]);
    args.extend(["--trajectory".into(), path(trajectory), "--out".into(), path(out)]);
    args.extend(extra.iter().map(|e| e.to_string()));
    opal_build(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// Assert success and return stdout.
pub fn ok(ran: Ran) -> String {
    assert!(ran.status.success(), "the run failed\n{}", ran.context());
    String::from_utf8_lossy(&ran.stdout).into_owned()
}

/// Assert success and return stderr (the summary lines).
#[cfg_attr(not(feature = "train"), allow(dead_code))]
pub fn ok_stderr(ran: Ran) -> String {
    assert!(ran.status.success(), "the run failed\n{}", ran.context());
    ran.stderr_text()
}

/// A readable name of an Arrow type, as `schemas/*.json` write them.
pub fn type_name(t: &arrow_schema::DataType) -> String {
    use arrow_schema::DataType as T;
    match t {
        T::UInt8 => "uint8".into(),
        T::UInt16 => "uint16".into(),
        T::UInt32 => "uint32".into(),
        T::UInt64 => "uint64".into(),
        T::Int32 => "int32".into(),
        T::Float32 => "float32".into(),
        T::Float64 => "float64".into(),
        T::Utf8 => "utf8".into(),
        T::Binary => "binary".into(),
        T::FixedSizeBinary(n) => format!("fixed_size_binary[{n}]"),
        T::List(f) => format!("list<{}>", type_name(f.data_type())),
        T::FixedSizeList(f, n) => format!("fixed_size_list<{}, {n}>", type_name(f.data_type())),
        other => format!("{other:?}"),
    }
}

/// Check the Arrow schema of a Parquet file against a `schemas/*.json` description.
pub fn check_schema(parquet: &Path, schema_json: &Path) {
    let schema = json(schema_json);
    let file = std::fs::File::open(parquet).unwrap();
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    let arrow = reader.schema();
    let fields = schema["fields"].as_array().unwrap();
    let names: Vec<&str> = arrow.fields().iter().map(|f| f.name().as_str()).collect();
    assert_eq!(arrow.fields().len(), fields.len(), "{}: fields {names:?}", parquet.display());
    for (f, want) in arrow.fields().iter().zip(fields) {
        assert_eq!(f.name(), want["name"].as_str().unwrap());
        assert_eq!(type_name(f.data_type()), want["type"].as_str().unwrap(), "type of {}", f.name());
        assert_eq!(f.is_nullable(), want["nullable"].as_bool().unwrap(), "nullability of {}", f.name());
        assert!(!want["description"].as_str().unwrap().is_empty());
    }
}
