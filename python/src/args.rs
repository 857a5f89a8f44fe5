//! Arguments checked before any work, with the exception Python code expects:
//! `ValueError` for an int out of range (not pyo3's `OverflowError`),
//! `TypeError` for what is not an image at all or a callback that cannot be
//! called.

use pyo3::exceptions::{PyOverflowError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyString};

/// What the image arguments take, for messages.
pub const IMAGE_FORMS: &str = "an array (H, W), (H, W, 3) or (H, W, 4) of uint8, uint16 or \
     float in 0..255, or a PIL image";

/// A whole number given as `name`: a negative or oversized int is a
/// `ValueError`, a float or str a `TypeError`.
pub fn count(value: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    value.extract::<usize>().map_err(|e| {
        let py = value.py();
        if !e.is_instance_of::<PyOverflowError>(py) {
            return PyTypeError::new_err(format!("{name}: {}", e.value(py)));
        }
        match value.lt(0) {
            Ok(true) => PyValueError::new_err(format!("{name} must be at least 1, got {value}")),
            _ => PyValueError::new_err(format!("{name} is too large: {value}")),
        }
    })
}

/// Refuses a callback that cannot be called before the run, not after it.
pub fn check_callable(callback: Option<&Py<PyAny>>, py: Python<'_>) -> PyResult<()> {
    match callback.map(|f| f.bind(py)) {
        Some(f) if !f.is_callable() => Err(PyTypeError::new_err(format!(
            "callback must be callable as callback(iteration, total), got {}",
            type_name(f)
        ))),
        _ => Ok(()),
    }
}

/// Refuses what `numpy.asarray` would turn into a 0-d array: a path, bytes,
/// None, a number. `what` names the argument ("left image"). Looked up on the type, as
/// a PIL image's `__array_interface__` copies its pixels when read.
pub fn check_array_like(obj: &Bound<'_, PyAny>, what: &str, expected: &str) -> PyResult<()> {
    let is = |attr: &str| obj.get_type().hasattr(attr);
    if obj.is_instance_of::<PyBytes>() {
        return Err(PyTypeError::new_err(format!(
            "{what} is bytes, not pixels: expected {expected}; decode an image file's \
             bytes with PIL.Image.open(io.BytesIO(data))"
        )));
    }
    if obj.is_instance_of::<PyString>() || is("__fspath__")? {
        return Err(PyTypeError::new_err(format!(
            "{what} is a path ({}), not pixels: expected {expected}; read files with \
             PIL.Image.open(path)",
            obj.repr()?
        )));
    }
    let mut array_like = false;
    for attr in ["__array__", "__array_interface__", "__len__"] {
        array_like |= is(attr)?;
    }
    if !array_like {
        return Err(PyTypeError::new_err(format!(
            "{what} is {}, not an array: expected {expected}",
            type_name(obj)
        )));
    }
    Ok(())
}

/// A shape as Python prints it: `(2, 3)`, `(5,)`, `()`.
pub fn shape(dims: &[usize]) -> String {
    match dims {
        [one] => format!("({one},)"),
        _ => {
            let dims: Vec<String> = dims.iter().map(usize::to_string).collect();
            format!("({})", dims.join(", "))
        }
    }
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    if obj.is_none() {
        return "None".to_string();
    }
    obj.get_type().name().map_or_else(
        |_| "an object".to_string(),
        |n| format!("a value of type {n}"),
    )
}
