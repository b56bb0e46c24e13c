//! hevsweep's Python module `hevsweep._native`: the library's calls with Python values in and
//! Arrow tables out. The pure-Python package (python/hevsweep) wraps it into the API a notebook
//! user calls (`Design`, `run`, `sweep`, `trace`, ... returning polars DataFrames).
//!
//! Every call that simulates runs on a worker thread with the GIL released; the calling thread
//! waits for it, checks for Ctrl-C (KeyboardInterrupt stops the worker at its next chunk or
//! simulator call) and passes progress to the caller's callback. Library errors become the
//! exceptions below, with the CLI's messages; a panic becomes `InternalError`, never an unwinding
//! across the boundary.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use arrow_array::{Array, RecordBatch, StructArray};
use pyo3::create_exception;
use pyo3::exceptions::{
    PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyUserWarning, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyCapsule, PyDict};

use hevsweep::choice::Choice;
use hevsweep::columns::Format;
use hevsweep::config::Kind;
use hevsweep::cycle::Cycle;
use hevsweep::design::{Design, RunSettings, Variant};
use hevsweep::gpu::GpuConfig;
use hevsweep::params::Params;
use hevsweep::pareto::{self, Objective};
use hevsweep::results::Outcome;
use hevsweep::run::RunEnd;
use hevsweep::simulator::Simulator;
use hevsweep::{study, Backend, Error};

create_exception!(
    _native,
    InputError,
    PyValueError,
    "A problem with an input (a design, a cycle, a map, a value given): the message names the file and the field."
);
create_exception!(
    _native,
    UsageError,
    PyValueError,
    "A value or a combination of arguments the call does not take."
);
create_exception!(
    _native,
    OutputError,
    PyOSError,
    "An output that could not be written (or one that is protected: a finished study without force=True)."
);
create_exception!(
    _native,
    DeviceError,
    PyRuntimeError,
    "A GPU problem: no adapter, a lost device, a failed dispatch."
);
create_exception!(
    _native,
    InternalError,
    PyRuntimeError,
    "A fault inside hevsweep (a bug): please report it with the message."
);

/// A library error as its Python exception.
fn py_err(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::Input { .. } => InputError::new_err(msg),
        Error::Output { .. } => OutputError::new_err(msg),
        Error::Usage(_) => UsageError::new_err(msg),
        Error::Device(_) => DeviceError::new_err(msg),
        Error::Internal(_) => InternalError::new_err(msg),
    }
}

fn usage(msg: impl Into<String>) -> PyErr {
    UsageError::new_err(msg.into())
}

/// The text of a panic's payload.
fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".into()
    }
}

/// The message of a run stopped by the caller.
const INTERRUPTED: &str = "interrupted";

/// What the worker shares with the waiting thread: the stop request and the progress.
#[derive(Default)]
struct Ctl {
    stop: AtomicBool,
    /// Set by the worker as it returns.
    finished: AtomicBool,
    /// (done, total, message, version): the version counts the updates.
    progress: Mutex<(u64, Option<u64>, String, u64)>,
}

impl Ctl {
    fn set(&self, done: u64, total: Option<u64>, msg: &str) {
        if let Ok(mut p) = self.progress.lock() {
            p.0 = done;
            p.1 = total;
            p.2 = msg.to_string();
            p.3 += 1;
        }
    }

    /// An error when the caller asked to stop.
    fn check(&self) -> hevsweep::Result<()> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(Error::Usage(INTERRUPTED.into()));
        }
        Ok(())
    }
}

/// Runs `work` on a worker thread with the GIL released; the calling thread passes progress to
/// `progress(done, total, message)`, and a KeyboardInterrupt (or an exception from the
/// callback) stops the worker at its next check and is raised once it has stopped.
fn background<T: Send>(
    py: Python<'_>,
    progress: Option<&Bound<'_, PyAny>>,
    work: impl FnOnce(&Ctl) -> hevsweep::Result<T> + Send,
) -> PyResult<T> {
    let ctl = Ctl::default();
    std::thread::scope(|s| {
        let ctl = &ctl;
        let handle = s.spawn(move || {
            let r = catch_unwind(AssertUnwindSafe(|| work(ctl)));
            ctl.finished.store(true, Ordering::Release);
            r
        });
        let mut seen = 0u64;
        let has_callback = progress.is_some();
        let mut raised: Option<PyErr> = None;
        loop {
            // Up to 100 ms without the GIL, back early when the worker ends or reports.
            let finished = py.detach(|| {
                for _ in 0..20 {
                    if ctl.finished.load(Ordering::Acquire) {
                        return true;
                    }
                    let moved =
                        has_callback && ctl.progress.lock().map(|p| p.3 != seen).unwrap_or(false);
                    if moved {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                ctl.finished.load(Ordering::Acquire)
            });
            if raised.is_none() {
                if let Err(e) = py.check_signals() {
                    ctl.stop.store(true, Ordering::Relaxed);
                    raised = Some(e);
                }
            }
            if let (Some(cb), None) = (progress, raised.as_ref()) {
                let now = ctl.progress.lock().map(|p| p.clone()).ok();
                if let Some((done, total, msg, version)) = now {
                    if version != seen {
                        seen = version;
                        if let Err(e) = cb.call1((done, total, msg)) {
                            ctl.stop.store(true, Ordering::Relaxed);
                            raised = Some(e);
                        }
                    }
                }
            }
            if finished {
                break;
            }
        }
        let out = handle.join();
        take_warnings(py)?;
        if let Some(e) = raised {
            return Err(e);
        }
        match out {
            Ok(Ok(Ok(v))) => Ok(v),
            Ok(Ok(Err(e))) => Err(py_err(e)),
            Ok(Err(p)) | Err(p) => Err(InternalError::new_err(format!(
                "internal error (a bug in hevsweep): {}",
                panic_text(p.as_ref())
            ))),
        }
    })
}

/// A Python value as the TOML value of a design key.
fn toml_value(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    use toml::Value;
    // bool before int: Python's bool is an int.
    if v.is_instance_of::<pyo3::types::PyBool>() {
        return Ok(Value::Boolean(v.extract::<bool>()?));
    }
    if v.is_instance_of::<pyo3::types::PyInt>() {
        return Ok(Value::Integer(v.extract::<i64>()?));
    }
    if v.is_instance_of::<pyo3::types::PyFloat>() {
        return Ok(Value::Float(v.extract::<f64>()?));
    }
    if let Ok(s) = v.extract::<String>() {
        return Ok(Value::String(s));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let k: String = k.extract()?;
            let sub = toml_value(&x, &format!("{key}.{k}"))?;
            t.insert(k, sub);
        }
        return Ok(Value::Table(t));
    }
    if let Ok(items) = v.try_iter() {
        let mut a = Vec::new();
        for x in items {
            a.push(toml_value(&x?, key)?);
        }
        return Ok(Value::Array(a));
    }
    // Other numbers (numpy's integers) as floats.
    if let Ok(x) = v.extract::<f64>() {
        return Ok(Value::Float(x));
    }
    Err(usage(format!(
        "{key}: {} is not a value a design key takes (a number, a string, a list or a table)",
        v.get_type().name()?
    )))
}

/// The keys a design override may set: every design key, and the `[sweep]` table's entries
/// (`sweep.sampling`, `sweep.axes` as a dict, ...), which the design's reading checks.
fn known_key(key: &str) -> bool {
    key.starts_with("sweep.") || hevsweep::keys::all().iter().any(|k| k.key == key)
}

/// The design at `path` with `overrides` (design keys to values) written over its file, as
/// the file with those lines would load.
fn design_of(path: &Path, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Design> {
    let Some(ov) = overrides.filter(|d| !d.is_empty()) else {
        return Design::load(path).map_err(py_err);
    };
    let text = hevsweep::input::read_text(path, hevsweep::input::MAX_DESIGN_BYTES)
        .map_err(|e| py_err(Error::input(path, format!("cannot read design: {e}"))))?;
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        py_err(Error::input(
            path,
            format!("not valid TOML: {}", e.message()),
        ))
    })?;
    for (k, v) in ov.iter() {
        let key: String = k.extract()?;
        if !known_key(&key) {
            return Err(usage(format!(
                "{key}: not a design key (hevsweep.keys() lists them)"
            )));
        }
        let value = toml_value(&v, &key)?;
        match key.split_once('.') {
            None => {
                table.insert(key, value);
            }
            Some((section, sub)) => {
                let entry = table
                    .entry(section.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                let Some(t) = entry.as_table_mut() else {
                    return Err(usage(format!(
                        "{key}: [{section}] of the design is not a table"
                    )));
                };
                t.insert(sub.to_string(), value);
            }
        }
    }
    let text = toml::to_string(&table)
        .map_err(|e| usage(format!("cannot write the design with its overrides: {e}")))?;
    Design::parse(path, &text).map_err(py_err)
}

/// The procedure and controller arguments of a call (`None`: the design's).
#[derive(FromPyObject, Default)]
#[pyo3(from_item_all)]
struct Settings {
    procedure: Option<String>,
    dn_km: Option<f64>,
    controller: Option<String>,
    soc_points: Option<usize>,
    soc_grid: Option<(f64, f64)>,
    soc_target: Option<f64>,
}

fn choice<T: Choice>(name: &str, v: &Option<String>) -> PyResult<Option<T>> {
    let Some(s) = v else { return Ok(None) };
    T::parse(s).map(Some).map_err(|_| {
        usage(format!(
            "{name}={s:?}: expected one of {}",
            T::words().join(", ")
        ))
    })
}

/// The library's warnings since the last [`take_warnings`] (the module's sink collects them,
/// from any thread).
static PENDING: Mutex<Vec<String>> = Mutex::new(Vec::new());

/// The library's collected warnings as Python `UserWarning`s.
fn take_warnings(py: Python<'_>) -> PyResult<()> {
    let lines = std::mem::take(&mut *PENDING.lock().unwrap_or_else(|e| e.into_inner()));
    warn_all(py, &lines)
}

/// Warnings as Python `UserWarning`s.
fn warn_all(py: Python<'_>, lines: &[String]) -> PyResult<()> {
    for w in lines {
        let c = std::ffi::CString::new(w.replace('\0', " ")).unwrap_or_default();
        PyErr::warn(py, &py.get_type::<PyUserWarning>(), &c, 2)?;
    }
    Ok(())
}

/// The design with the call's procedure and controller applied.
fn design_with(
    py: Python<'_>,
    path: &Path,
    overrides: Option<&Bound<'_, PyDict>>,
    settings: &Settings,
) -> PyResult<Design> {
    let mut design = design_of(path, overrides)?;
    let s = RunSettings {
        procedure: choice::<Kind>("procedure", &settings.procedure)?,
        dn_km: settings.dn_km,
        controller: choice::<hevsweep::config::Controller>("controller", &settings.controller)?,
        soc_points: settings.soc_points,
        soc_grid: settings.soc_grid,
        soc_target: settings.soc_target,
    };
    let warnings = design.apply(&s).map_err(py_err)?;
    take_warnings(py)?;
    warn_all(py, &warnings)?;
    Ok(design)
}

fn backend_of(name: &str) -> PyResult<Backend> {
    choice::<Backend>("backend", &Some(name.to_string())).map(|b| b.unwrap_or(Backend::Auto))
}

/// A table of results (or of a trace) that Python reads without a copy: the Arrow C data
/// interface (`__arrow_c_array__`, as pyarrow and polars take it).
#[pyclass(frozen, module = "hevsweep._native")]
struct ArrowTable {
    batch: RecordBatch,
}

#[pymethods]
impl ArrowTable {
    /// The table as the Arrow PyCapsule pair (schema, array) of a struct array.
    #[pyo3(signature = (requested_schema=None))]
    fn __arrow_c_array__<'py>(
        &self,
        py: Python<'py>,
        requested_schema: Option<Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyCapsule>, Bound<'py, PyCapsule>)> {
        let _ = requested_schema;
        let data = StructArray::from(self.batch.clone()).into_data();
        let (array, schema) = arrow_array::ffi::to_ffi(&data)
            .map_err(|e| InternalError::new_err(format!("arrow export: {e}")))?;
        let schema = PyCapsule::new_with_value(py, schema, c"arrow_schema")?;
        let array = PyCapsule::new_with_value(py, array, c"arrow_array")?;
        Ok((schema, array))
    }

    #[getter]
    fn num_rows(&self) -> usize {
        self.batch.num_rows()
    }

    #[getter]
    fn column_names(&self) -> Vec<String> {
        self.batch
            .schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect()
    }
}

fn arrow(t: &study::Table) -> hevsweep::Result<ArrowTable> {
    Ok(ArrowTable {
        batch: t.record_batch()?,
    })
}

/// Every design key: its unit, whether it can be swept, its meaning (`hevsweep keys --json`).
#[pyfunction]
fn keys(py: Python<'_>) -> PyResult<Py<PyAny>> {
    let text = serde_json::to_string(&hevsweep::keys::all())
        .map_err(|e| InternalError::new_err(e.to_string()))?;
    json_loads(py, &text)
}

fn json_loads(py: Python<'_>, text: &str) -> PyResult<Py<PyAny>> {
    let json = py.import("json")?;
    Ok(json.call_method1("loads", (text,))?.unbind())
}

/// What a design is: its name, variants, sweep, procedure, objectives, base values.
#[pyfunction]
#[pyo3(signature = (path, overrides=None))]
fn design_info(
    py: Python<'_>,
    path: PathBuf,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<Py<PyAny>> {
    let d = design_of(&path, overrides)?;
    let base: serde_json::Map<String, serde_json::Value> = Params::KEYS
        .iter()
        .map(|k| (k.to_string(), serde_json::json!(d.base.get(k))))
        .collect();
    let set = hevsweep::sweep::VariantSet::from_design(&d).map_err(py_err)?;
    let spec = d.sweep_spec.as_ref();
    let info = serde_json::json!({
        "path": d.path.display().to_string(),
        "name": d.name,
        "cycle": d.cycle.as_ref().map(|c| c.display().to_string()),
        "variants": set.len(),
        "variant_names": d.variants.iter().map(|v| v.name.clone()).collect::<Vec<_>>(),
        "has_sweep": spec.is_some(),
        "axes": spec.map(|s| s.axis_keys().iter().map(|k| k.to_string()).collect::<Vec<_>>()).unwrap_or_default(),
        "objectives": spec.and_then(|s| s.objectives.as_ref()).map(|o| o.iter().map(|x| x.spec()).collect::<Vec<_>>()),
        "procedure": match d.settings.procedure.kind { Kind::Single => "single", Kind::Wltp => "wltp" },
        "controller": format!("{:?}", d.controller.kind).to_lowercase(),
        "s_price": d.s_price,
        "base": base,
    });
    json_loads(py, &info.to_string())
}

/// Variants as `Design::with_variants` takes them: a name and (key, value) pairs each.
type VariantRows = Vec<(String, Vec<(String, f64)>)>;

/// The variants of a call: names and one value per key and row.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
struct VariantsArg {
    keys: Vec<String>,
    /// Column-major: `columns[k][i]` is key k of variant i.
    columns: Vec<Vec<f64>>,
    names: Option<Vec<String>>,
}

impl VariantsArg {
    fn rows(&self) -> PyResult<VariantRows> {
        let n = self.columns.first().map_or(0, Vec::len);
        if self.columns.len() != self.keys.len() || self.columns.iter().any(|c| c.len() != n) {
            return Err(usage(
                "variants: every column needs a key and the same length",
            ));
        }
        if let Some(names) = &self.names {
            if names.len() != n {
                return Err(usage(format!(
                    "variants: {} names for {n} rows",
                    names.len()
                )));
            }
        }
        Ok((0..n)
            .map(|i| {
                let name = match &self.names {
                    Some(v) => v[i].clone(),
                    None => format!("variant{i}"),
                };
                let vals = self
                    .keys
                    .iter()
                    .zip(&self.columns)
                    .map(|(k, c)| (k.clone(), c[i]))
                    .collect();
                (name, vals)
            })
            .collect())
    }
}

/// Every variant over each cycle (the WLTP procedure: one cycle, its figures), in chunks of
/// `chunk` variants: the rows of `hevsweep run`'s results.csv, in its order.
#[pyfunction]
#[pyo3(signature = (path, overrides=None, variants=None, cycles=Vec::new(), settings=None, backend="auto", progress=None, chunk=256))]
#[allow(clippy::too_many_arguments)]
fn run(
    py: Python<'_>,
    path: PathBuf,
    overrides: Option<&Bound<'_, PyDict>>,
    variants: Option<VariantsArg>,
    cycles: Vec<PathBuf>,
    settings: Option<Settings>,
    backend: &str,
    progress: Option<&Bound<'_, PyAny>>,
    chunk: usize,
) -> PyResult<ArrowTable> {
    let settings = settings.unwrap_or_default();
    let mut design = design_with(py, &path, overrides, &settings)?;
    if let Some(v) = &variants {
        design = design.with_variants(&v.rows()?).map_err(py_err)?;
    }
    if design.sweep_spec.is_some() {
        return Err(usage(format!(
            "{}: the design has a [sweep]: run it with hevsweep.sweep(), or give variants=",
            design.path.display()
        )));
    }
    if design.controller.kind == hevsweep::config::Controller::Both {
        return Err(usage(
            "run: controller='both' compares the two in a study's results (hevsweep.sweep); use 'ecms' or 'dp' here",
        ));
    }
    let backend = backend_of(backend)?;
    let chunk = chunk.max(1);
    background(py, progress, move |ctl| {
        let cycles = design.cycles(&cycles, "cycles=[FILE]")?;
        let sim = Simulator::for_design(&design, backend, GpuConfig::default())?;
        hevsweep::progress::allow_within(false);
        let wltp = design.settings.procedure.kind == Kind::Wltp;
        if wltp && cycles.len() != 1 {
            return Err(Error::Usage(format!(
                "procedure wltp repeats one cycle, {} were given",
                cycles.len()
            )));
        }
        let n = design.variants.len();
        let total = Some((n * cycles.len()) as u64);
        ctl.set(0, total, "starting");
        let chunks: Vec<&[Variant]> = design.variants.chunks(chunk).collect();
        if wltp {
            let mut segment = sim.segment(&design.powertrain);
            let mut rows = Vec::with_capacity(n);
            for part in chunks {
                ctl.check()?;
                let offset = rows.len();
                let mut d = design.clone();
                d.variants = part.to_vec();
                let mut call = |ps: &[Params], c: &Cycle| -> hevsweep::Result<Vec<RunEnd>> {
                    ctl.check()?;
                    segment(ps, c)
                };
                for mut r in study::design_rows(&d, &cycles[0], &mut call)? {
                    r.0.variant += offset;
                    rows.push(r);
                }
                ctl.set(rows.len() as u64, total, "wltp procedure");
            }
            return arrow(&study::rows_table(&design, &rows)?);
        }
        let mut per_cycle: Vec<Vec<Outcome>> = vec![Vec::with_capacity(n); cycles.len()];
        let mut done = 0u64;
        let mut offset = 0;
        for part in chunks {
            for (c, out) in cycles.iter().zip(per_cycle.iter_mut()) {
                ctl.check()?;
                let params: Vec<Params> = part.iter().map(|v| v.params).collect();
                let run = sim.run(&design.powertrain, &params, c, Default::default())?;
                let pt = &design.powertrain;
                for mut o in hevsweep::results::outcomes(pt, part, c, &run.ends) {
                    o.variant += offset;
                    out.push(o);
                }
                done += part.len() as u64;
                ctl.set(done, total, &c.name);
            }
            offset += part.len();
        }
        let rows: Vec<Outcome> = per_cycle.into_iter().flatten().collect();
        arrow(&study::outcomes_table(&rows)?)
    })
}

/// The options of a study call.
#[derive(FromPyObject, Default)]
#[pyo3(from_item_all)]
struct StudyArg {
    out: PathBuf,
    shard: Option<String>,
    resume: bool,
    force: bool,
    discard_unfinished: bool,
    limit: Option<usize>,
    batch_size: Option<usize>,
    device_batch: Option<usize>,
    objectives: Option<Vec<String>>,
    format: String,
    weights: Vec<f64>,
}

/// A study into `out` as `hevsweep sweep` runs it; returns summary.json's object.
#[pyfunction]
#[pyo3(signature = (path, study_args, overrides=None, cycles=Vec::new(), settings=None, backend="auto", progress=None))]
#[allow(clippy::too_many_arguments)]
fn sweep(
    py: Python<'_>,
    path: PathBuf,
    study_args: StudyArg,
    overrides: Option<&Bound<'_, PyDict>>,
    cycles: Vec<PathBuf>,
    settings: Option<Settings>,
    backend: &str,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<Py<PyAny>> {
    let settings = settings.unwrap_or_default();
    let design = design_with(py, &path, overrides, &settings)?;
    let a = study_args;
    let mut opts = study::StudyOptions::new(&a.out);
    if let Some(sh) = &a.shard {
        opts.shard = study::Shard::parse(sh).map_err(py_err)?;
    }
    if a.discard_unfinished && !a.force {
        return Err(usage("discard_unfinished=True needs force=True"));
    }
    opts.limit = a.limit;
    opts.resume = a.resume;
    opts.force = a.force;
    opts.discard_unfinished = a.discard_unfinished;
    if let Some(b) = a.batch_size {
        opts.batch_size = b;
    }
    opts.quiet = true;
    opts.format = choice::<Format>("format", &Some(a.format.clone()))?.unwrap_or(Format::Csv);
    if let Some(list) = &a.objectives {
        let parsed: hevsweep::Result<Vec<Objective>> =
            list.iter().map(|o| Objective::parse(o)).collect();
        opts.objectives = Some(parsed.map_err(|e| usage(format!("objectives: {e}")))?);
    }
    if a.device_batch == Some(0) {
        return Err(usage("device_batch must be >= 1"));
    }
    // 0: the simulator's own (`Simulator::device_batch`).
    opts.device_batch = a.device_batch.unwrap_or(0);
    let backend = backend_of(backend)?;
    let out = a.out.clone();
    let report = background(py, progress, move |ctl| {
        let cycles = study::study_cycles(&design, &cycles, &a.weights)?;
        let sim = Simulator::for_design(&design, backend, GpuConfig::default())?;
        hevsweep::progress::allow_within(false);
        let mut variants = 0u64;
        let mut calls = 0u64;
        let mut before = |ps: &[Params], c: &Cycle| -> hevsweep::Result<()> {
            ctl.check()?;
            calls += 1;
            variants += ps.len() as u64;
            ctl.set(
                variants,
                None,
                &format!(
                    "simulator call {calls}: {} variant(s) on {}",
                    ps.len(),
                    c.name
                ),
            );
            Ok(())
        };
        study::run_on_with(&design, &cycles, &opts, &sim, &mut before)
    });
    let report = match report {
        Err(e)
            if e.is_instance_of::<PyKeyboardInterrupt>(py)
                || (e.is_instance_of::<UsageError>(py) && e.value(py).to_string() == INTERRUPTED) =>
        {
            return Err(PyKeyboardInterrupt::new_err(format!(
                "interrupted: the finished batches are kept in {}; sweep(..., resume=True) continues the run",
                out.display()
            )))
        }
        r => r?,
    };
    let text = serde_json::to_string(&report.summary)
        .map_err(|e| InternalError::new_err(e.to_string()))?;
    json_loads(py, &text)
}

/// Joins shard folders into `out` as one unsharded run writes it; returns summary.json's object.
#[pyfunction]
#[pyo3(signature = (dirs, out, force=false, discard_unfinished=false))]
fn merge(
    py: Python<'_>,
    dirs: Vec<PathBuf>,
    out: PathBuf,
    force: bool,
    discard_unfinished: bool,
) -> PyResult<Py<PyAny>> {
    let report = background(py, None, move |_| {
        study::merge_with(&dirs, &out, force, discard_unfinished)
    })?;
    let text = serde_json::to_string(&report.summary)
        .map_err(|e| InternalError::new_err(e.to_string()))?;
    json_loads(py, &text)
}

/// One variant step by step (`hevsweep trace`): the step table, the variant's results row
/// (as a one-row table) and the note on what was driven.
#[pyfunction]
#[pyo3(signature = (path, overrides=None, variant=0, cycle=None, settings=None, backend="auto"))]
fn trace(
    py: Python<'_>,
    path: PathBuf,
    overrides: Option<&Bound<'_, PyDict>>,
    variant: usize,
    cycle: Option<PathBuf>,
    settings: Option<Settings>,
    backend: &str,
) -> PyResult<(ArrowTable, ArrowTable, Option<String>)> {
    let settings = settings.unwrap_or_default();
    let design = design_with(py, &path, overrides, &settings)?;
    let backend = backend_of(backend)?;
    background(py, None, move |_| {
        let given: Vec<PathBuf> = cycle.into_iter().collect();
        let cycle = design.cycles(&given, "cycle=FILE")?.remove(0);
        let v = hevsweep::simulator::trace_variant_of(&design, variant)?;
        let sim = Simulator::for_design(&design, backend, GpuConfig::default())?;
        hevsweep::progress::allow_within(false);
        let t = sim.trace_design(&design, variant, &v, &cycle)?;
        let steps = study::serialized_table(&t.rows, Default::default())?;
        let kinds = hevsweep::columns::kinds_of(&[&hevsweep::results::TraceRow::default()]);
        let steps = ArrowTable {
            batch: steps.record_batch_of(&kinds)?,
        };
        let row = arrow(&study::outcomes_table(std::slice::from_ref(&t.outcome))?)?;
        Ok((steps, row, t.note))
    })
}

/// The indices of the non-dominated rows: `values[k][i]` is objective k of row i, `maximise[k]`
/// its sense (`pareto::front`).
#[pyfunction]
fn front(values: Vec<Vec<f64>>, maximise: Vec<bool>) -> PyResult<Vec<usize>> {
    if values.len() != maximise.len() || !(2..=3).contains(&values.len()) {
        return Err(usage("a front needs 2 or 3 objectives, each with a sense"));
    }
    let n = values[0].len();
    if values.iter().any(|v| v.len() != n) {
        return Err(usage("every objective needs one value per row"));
    }
    let senses: Vec<pareto::Sense> = maximise
        .iter()
        .map(|&m| {
            if m {
                pareto::Sense::Max
            } else {
                pareto::Sense::Min
            }
        })
        .collect();
    Ok(pareto::front(&values, &senses))
}

/// An objective "column:min|max" parsed: (column, maximise).
#[pyfunction]
fn objective(spec: &str) -> PyResult<(String, bool)> {
    let o = Objective::parse(spec).map_err(|e| usage(format!("objectives: {e}")))?;
    Ok((o.column, o.sense == pareto::Sense::Max))
}

/// The WLTP utility factor at a distance (Sub-Annex 8 Appendix 5).
#[pyfunction]
#[pyo3(signature = (km, dn_km=800.0))]
fn uf(km: f64, dn_km: f64) -> PyResult<f64> {
    hevsweep::tools::utility_factor(km, dn_km).map_err(py_err)
}

/// The aging law for one cell at constant C-rate and temperature (`hevsweep aging`).
#[pyfunction]
#[pyo3(signature = (c_rate, temp_c, c_nom=1.0, t_nom_c=25.0, capacity_ah=2.3, eol_pct=20.0, throughput_directions=2.0))]
fn aging(
    py: Python<'_>,
    c_rate: f64,
    temp_c: f64,
    c_nom: f64,
    t_nom_c: f64,
    capacity_ah: f64,
    eol_pct: f64,
    throughput_directions: f64,
) -> PyResult<Py<PyAny>> {
    let f = hevsweep::tools::aging_figures(
        c_rate,
        temp_c,
        c_nom,
        t_nom_c,
        capacity_ah,
        eol_pct,
        throughput_directions,
    )
    .map_err(py_err)?;
    warn_all(py, &f.warnings)?;
    let text = serde_json::to_string(&f).map_err(|e| InternalError::new_err(e.to_string()))?;
    json_loads(py, &text)
}

/// One cell of the design under constant current from rest (`hevsweep cell --json`).
#[pyfunction]
#[pyo3(signature = (path, c_rate, charge=false, overrides=None))]
fn cell(
    py: Python<'_>,
    path: PathBuf,
    c_rate: f64,
    charge: bool,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<Py<PyAny>> {
    let design = design_of(&path, overrides)?;
    let run = hevsweep::tools::cell_run(&design, c_rate, charge).map_err(py_err)?;
    let v = hevsweep::tools::cell_json(c_rate, &run);
    json_loads(py, &v.to_string())
}

/// The Parquet results file (or a study's pareto.parquet) read back as the CSV's text, to the
/// byte: what `merge` reads.
#[pyfunction]
fn parquet_as_csv(path: PathBuf) -> PyResult<String> {
    let t = study::Table::read_parquet(&path).map_err(py_err)?;
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(&t.header)
        .map_err(|e| InternalError::new_err(e.to_string()))?;
    for r in &t.rows {
        w.write_record(r)
            .map_err(|e| InternalError::new_err(e.to_string()))?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| InternalError::new_err(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| InternalError::new_err(e.to_string()))
}

/// A results (or pareto) CSV file as the typed table its Parquet file holds.
#[pyfunction]
fn read_table(path: PathBuf) -> PyResult<ArrowTable> {
    let t = study::Table::read(&path).map_err(py_err)?;
    arrow(&t).map_err(py_err)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    hevsweep::warn::set_sink(Some(std::sync::Arc::new(|w: &str| {
        PENDING
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(w.to_string())
    })));
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("UsageError", py.get_type::<UsageError>())?;
    m.add("OutputError", py.get_type::<OutputError>())?;
    m.add("DeviceError", py.get_type::<DeviceError>())?;
    m.add("InternalError", py.get_type::<InternalError>())?;
    m.add_class::<ArrowTable>()?;
    m.add_function(wrap_pyfunction!(keys, m)?)?;
    m.add_function(wrap_pyfunction!(design_info, m)?)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(merge, m)?)?;
    m.add_function(wrap_pyfunction!(trace, m)?)?;
    m.add_function(wrap_pyfunction!(front, m)?)?;
    m.add_function(wrap_pyfunction!(objective, m)?)?;
    m.add_function(wrap_pyfunction!(uf, m)?)?;
    m.add_function(wrap_pyfunction!(aging, m)?)?;
    m.add_function(wrap_pyfunction!(cell, m)?)?;
    m.add_function(wrap_pyfunction!(parquet_as_csv, m)?)?;
    m.add_function(wrap_pyfunction!(read_table, m)?)?;
    Ok(())
}
