//! Reading numpy inputs without needless copies, and handing Rust buffers to numpy
//! without any.
use numpy::{Element, IntoPyArray, PyArrayDyn, PyArrayLikeDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::value_error;

/// A small input (joints, rotations) copied into row-major f64.
pub struct Input<T> {
    pub data: Vec<T>,
    pub shape: Vec<usize>,
}

/// Shape and C-contiguity of a numpy array, read without touching its data.
pub fn array_layout(obj: &Bound<'_, PyAny>) -> Option<(Vec<usize>, bool)> {
    let a = obj.downcast::<numpy::PyUntypedArray>().ok()?;
    Some((a.shape().to_vec(), a.is_c_contiguous()))
}

/// Floats as f64, converting any numeric dtype once.
pub fn f64_input(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Input<f64>> {
    let array: PyArrayLikeDyn<'_, f64, numpy::AllowTypeChange> = obj.extract().map_err(|e| not_numeric(obj, what, e))?;
    let shape = array.shape().to_vec();
    // `as_slice` also accepts Fortran order, which would scramble rows: only C order is
    // read in place; `iter` walks logical (C) order for everything else.
    let data = if array.is_c_contiguous() {
        array.as_slice().map_err(|_| value_error(format!("{what} is not readable")))?.to_vec()
    } else {
        array.as_array().iter().copied().collect()
    };
    Ok(Input { data, shape })
}

/// "`what` must be a numeric array" for an input numpy could not convert, except numpy's own
/// MemoryError (a conversion too large for the memory), which stays what it is.
fn not_numeric(obj: &Bound<'_, PyAny>, what: &str, err: PyErr) -> PyErr {
    if err.is_instance_of::<pyo3::exceptions::PyMemoryError>(obj.py()) {
        return err;
    }
    value_error(format!("{what} must be a numeric array, got {}", type_name(obj)))
}

/// Raw force counts of any integer or float dtype, read in place when contiguous.
pub enum Forces<'py> {
    F32(numpy::PyReadonlyArrayDyn<'py, f32>),
    F64(numpy::PyReadonlyArrayDyn<'py, f64>),
    I16(numpy::PyReadonlyArrayDyn<'py, i16>),
    I32(numpy::PyReadonlyArrayDyn<'py, i32>),
    I64(numpy::PyReadonlyArrayDyn<'py, i64>),
    U8(numpy::PyReadonlyArrayDyn<'py, u8>),
    I8(numpy::PyReadonlyArrayDyn<'py, i8>),
}

fn contiguous<'py, T: Element>(obj: &Bound<'py, PyAny>) -> Option<numpy::PyReadonlyArrayDyn<'py, T>> {
    let array = obj.downcast::<PyArrayDyn<T>>().ok()?;
    if array.is_c_contiguous() {
        array.try_readonly().ok()
    } else {
        None
    }
}

impl<'py> Forces<'py> {
    pub fn extract(obj: &Bound<'py, PyAny>) -> PyResult<Forces<'py>> {
        if let Some(a) = contiguous::<f32>(obj) {
            return Ok(Forces::F32(a));
        }
        if let Some(a) = contiguous::<i16>(obj) {
            return Ok(Forces::I16(a));
        }
        if let Some(a) = contiguous::<i32>(obj) {
            return Ok(Forces::I32(a));
        }
        if let Some(a) = contiguous::<i64>(obj) {
            return Ok(Forces::I64(a));
        }
        if let Some(a) = contiguous::<u8>(obj) {
            return Ok(Forces::U8(a));
        }
        if let Some(a) = contiguous::<i8>(obj) {
            return Ok(Forces::I8(a));
        }
        // Anything else (f64, lists, strided views, other dtypes) becomes contiguous f64.
        let array = obj
            .extract::<PyArrayLikeDyn<'py, f64, numpy::AllowTypeChange>>()
            .map_err(|e| not_numeric(obj, "raw_force", e))?;
        if array.is_c_contiguous() {
            return Ok(Forces::F64((*array).clone()));
        }
        let owned = array.as_array().as_standard_layout().into_owned();
        Ok(Forces::F64(owned.into_pyarray(obj.py()).readonly()))
    }

    pub fn shape(&self) -> Vec<usize> {
        match self {
            Forces::F32(a) => a.shape().to_vec(),
            Forces::F64(a) => a.shape().to_vec(),
            Forces::I16(a) => a.shape().to_vec(),
            Forces::I32(a) => a.shape().to_vec(),
            Forces::I64(a) => a.shape().to_vec(),
            Forces::U8(a) => a.shape().to_vec(),
            Forces::I8(a) => a.shape().to_vec(),
        }
    }
}

/// Dispatch a generic closure over the dtype of a `Forces`, with the GIL released.
#[macro_export]
macro_rules! with_forces {
    ($py:expr, $forces:expr, |$slice:ident| $body:expr) => {
        $crate::with_forces!(@arms $py, $forces, $slice, $body, F32 F64 I16 I32 I64 U8 I8)
    };
    (@arms $py:expr, $forces:expr, $slice:ident, $body:expr, $($variant:ident)*) => {
        match &$forces {
            $($crate::arrays::Forces::$variant(a) => {
                let $slice = a.as_slice().map_err(|_| $crate::errors::value_error("raw_force is not readable"))?;
                $py.allow_threads(|| $body)
            })*
        }
    };
}

/// Move a Rust buffer into a numpy array of the given shape (no copy, one array object).
pub fn to_numpy<'py, T: Element>(py: Python<'py>, data: Vec<T>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    let array = numpy::ndarray::ArrayD::from_shape_vec(numpy::ndarray::IxDyn(shape), data)
        .map_err(|e| value_error(format!("internal shape error: {e}")))?;
    Ok(array.into_pyarray(py).into_any())
}

pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
}
