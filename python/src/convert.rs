//! python › convert: values between Python and the crate's files — a nested dict as the TOML
//! table a config file holds (and back), a JSON value (`summary.json`, a record) as Python
//! objects — and the crate's errors as Python exceptions.

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use pickplace_rl::error::{CheckpointError, ConfigError, WriteError};

pub fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// An error of a run as the Python exception that fits it: a rejected config is a
/// `ValueError`, a file that could not be written an `OSError`, anything else a `RuntimeError`;
/// the message carries the whole chain of causes.
pub fn run_error(e: anyhow::Error) -> PyErr {
    let message = format!("{e:#}");
    if e.downcast_ref::<ConfigError>().is_some() || e.downcast_ref::<CheckpointError>().is_some() {
        PyValueError::new_err(message)
    } else if e.downcast_ref::<WriteError>().is_some() {
        PyOSError::new_err(message)
    } else {
        PyRuntimeError::new_err(message)
    }
}

/// A checkpoint that does not load, as a `ValueError` naming the file and why (its I/O cause
/// too: `CheckpointError::Io` shows only the path).
pub fn checkpoint_error(e: CheckpointError) -> PyErr {
    let mut message = e.to_string();
    if let CheckpointError::Io { source, .. } = &e {
        message = format!("{message}: {source}");
    }
    PyValueError::new_err(message)
}

/// A Python value as a TOML value: dict → table (string keys), list or tuple → array, bool,
/// int (64-bit), float, str. `None` means "absent" (TOML has no null): `Ok(None)`, and its key
/// is left out of the table. `path` is the dotted key shown in errors; `depth` the tables and
/// lists around `value`, refused past [`MAX_DEPTH`] (a self-referencing dict recursed until
/// the stack overflowed).
fn to_toml(value: &Bound<'_, PyAny>, path: &str, depth: usize) -> PyResult<Option<toml::Value>> {
    let shown = if path.is_empty() { "config" } else { path };
    if depth > MAX_DEPTH {
        return Err(value_error(format!(
            "config field {shown} is nested more than {MAX_DEPTH} tables or lists deep \
             (a dict that contains itself?): a config nests 4 at most (env.noise.slip_at[i])"
        )));
    }
    if value.is_none() {
        return Ok(None);
    }
    // bool before int: Python's bool is an int.
    if let Ok(b) = value.cast::<PyBool>() {
        return Ok(Some(toml::Value::Boolean(b.is_true())));
    }
    if value.is_instance_of::<PyInt>() || is_numpy_integer(value) {
        let i: i64 = value.extract().map_err(|_| {
            value_error(format!(
                "config field {shown} = {value} is out of range: expected a 64-bit integer"
            ))
        })?;
        return Ok(Some(toml::Value::Integer(i)));
    }
    if value.is_instance_of::<PyFloat>() || is_numpy_float(value) {
        return Ok(Some(toml::Value::Float(value.extract()?)));
    }
    if let Ok(s) = value.cast::<PyString>() {
        return Ok(Some(toml::Value::String(s.to_cow()?.into_owned())));
    }
    if let Ok(d) = value.cast::<PyDict>() {
        return table_at(d, path, depth + 1).map(|t| Some(toml::Value::Table(t)));
    }
    if value.is_instance_of::<PyList>() || value.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (i, item) in value.try_iter()?.enumerate() {
            let item = item?;
            let at = format!("{shown}[{i}]");
            match to_toml(&item, &at, depth + 1)? {
                Some(v) => items.push(v),
                None => {
                    return Err(value_error(format!(
                        "config field {at} is None: a list holds no absent values"
                    )));
                }
            }
        }
        return Ok(Some(toml::Value::Array(items)));
    }
    Err(PyTypeError::new_err(format!(
        "config field {shown} = {value} is a {}: expected a dict, list, bool, int, float or str \
         (the TOML file's structure)",
        value.get_type().name()?
    )))
}

fn is_numpy_integer(value: &Bound<'_, PyAny>) -> bool {
    is_numpy(value, "integer")
}

fn is_numpy_float(value: &Bound<'_, PyAny>) -> bool {
    is_numpy(value, "floating")
}

/// Whether `value` is an instance of numpy's scalar class `class` (`np.int64(3)` is an
/// `integer`; numpy is a dependency of the package, so it is always importable).
fn is_numpy(value: &Bound<'_, PyAny>, class: &str) -> bool {
    value
        .py()
        .import("numpy")
        .and_then(|np| np.getattr(class))
        .and_then(|c| value.is_instance(&c))
        .unwrap_or(false)
}

/// The most tables and lists a config dict may nest (a real config nests 4: the config, `env`,
/// `env.noise` and the list `env.noise.slip_at`).
pub const MAX_DEPTH: usize = 16;

/// A dict as a TOML table; every key must be a string.
pub fn table(dict: &Bound<'_, PyDict>, path: &str) -> PyResult<toml::Table> {
    table_at(dict, path, 1)
}

fn table_at(dict: &Bound<'_, PyDict>, path: &str, depth: usize) -> PyResult<toml::Table> {
    let mut table = toml::Table::new();
    for (k, v) in dict.iter() {
        let key: String = k.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "config key {k:?} in {} is not a string",
                if path.is_empty() { "config" } else { path }
            ))
        })?;
        let at = if path.is_empty() {
            key.clone()
        } else {
            format!("{path}.{key}")
        };
        if let Some(value) = to_toml(&v, &at, depth)? {
            table.insert(key, value);
        }
    }
    Ok(table)
}

/// A TOML value as Python objects (tables as dicts, arrays as lists).
pub fn from_toml<'py>(py: Python<'py>, value: &toml::Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match value {
        toml::Value::String(s) => s.into_pyobject(py)?.into_any(),
        toml::Value::Integer(i) => i.into_pyobject(py)?.into_any(),
        toml::Value::Float(f) => f.into_pyobject(py)?.into_any(),
        toml::Value::Boolean(b) => b.into_pyobject(py)?.to_owned().into_any(),
        toml::Value::Datetime(d) => d.to_string().into_pyobject(py)?.into_any(),
        toml::Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(from_toml(py, item)?)?;
            }
            list.into_any()
        }
        toml::Value::Table(t) => {
            let dict = PyDict::new(py);
            for (k, v) in t {
                dict.set_item(k, from_toml(py, v)?)?;
            }
            dict.into_any()
        }
    })
}

/// A JSON value as Python objects, as `json.loads` would give it (integers stay integers).
pub fn from_json<'py>(py: Python<'py>, value: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match value {
        serde_json::Value::Null => py.None().into_bound(py),
        serde_json::Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        serde_json::Value::Number(n) => {
            if let Some(u) = n.as_u64() {
                u.into_pyobject(py)?.into_any()
            } else if let Some(i) = n.as_i64() {
                i.into_pyobject(py)?.into_any()
            } else {
                n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any()
            }
        }
        serde_json::Value::String(s) => s.into_pyobject(py)?.into_any(),
        serde_json::Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(from_json(py, item)?)?;
            }
            list.into_any()
        }
        serde_json::Value::Object(map) => {
            let dict = PyDict::new(py);
            for (k, v) in map {
                dict.set_item(k, from_json(py, v)?)?;
            }
            dict.into_any()
        }
    })
}
