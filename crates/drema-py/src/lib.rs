//! drema-py: thin pyo3 bindings over drema's library crates, built by maturin into
//! `drema._drema` (abi3, CPython ≥ 3.9). Each function is a short adapter; the logic lives in
//! the Rust crates. Heavy calls release the GIL.

use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

create_exception!(
    _drema,
    DremaError,
    PyException,
    "Base of every error raised by drema."
);
create_exception!(
    _drema,
    FormatError,
    DremaError,
    "An episode file is unreadable or invalid; the message names the file and the problem."
);

/// Validates the episode at `path` and returns its summary (task, topics, cameras, keyframes,
/// duration) as a JSON string. Raises `FormatError` naming the file and the problem.
#[pyfunction]
fn inspect_json(py: Python<'_>, path: std::path::PathBuf) -> PyResult<String> {
    let result = py.detach(|| {
        let reader = drema_core::format::EpisodeReader::open(&path)?;
        drema_core::format::EpisodeSummary::of(&reader)
    });
    let summary = result.map_err(|e| FormatError::new_err(e.to_string()))?;
    serde_json::to_string(&summary).map_err(|e| DremaError::new_err(e.to_string()))
}

#[pymodule]
fn _drema(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", drema_core::VERSION)?;
    m.add(
        "FORMAT_VERSION",
        drema_core::format::FORMAT_VERSION.to_string(),
    )?;
    m.add("DremaError", m.py().get_type::<DremaError>())?;
    m.add("FormatError", m.py().get_type::<FormatError>())?;
    m.add_function(wrap_pyfunction!(inspect_json, m)?)?;
    Ok(())
}
