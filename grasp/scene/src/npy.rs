//! `np.save`d Python objects (`allow_pickle=True`): the `.npy` wrapper of an object array and the
//! pickle inside it, read into `serde_pickle` values; numpy arrays inside come out as their
//! `__setstate__` tuples, which [`floats`] turns into numbers.

use serde_pickle::{HashableValue, Value};

use crate::Real;

/// The value pickled in an `.npy` object array (`np.save(f, obj, allow_pickle=True)`).
pub fn npy_pickle(bytes: &[u8]) -> Result<Value, String> {
    // .npy: magic, version, header length, a Python-literal header, then the data — for object
    // arrays, a pickle. The header tells nothing we need beyond its length.
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (bad magic)".into());
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => {
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let data = bytes.get(start + len..).ok_or("truncated .npy header")?;
    let header = String::from_utf8_lossy(&bytes[start..start + len]);
    if !header.contains("'|O'") {
        return Err("not an object array (np.save of a dict is expected)".into());
    }
    let opts =
        serde_pickle::DeOptions::new().keep_restore_state().replace_unresolved_globals().decode_strings();
    serde_pickle::value_from_slice(data, opts).map_err(|e| format!("bad pickle: {e}"))
}

/// A pickled numpy array arrives (with restore state kept) as its `__setstate__` tuple
/// `(version, shape, dtype, fortran, data)`; a 0-d object array's data is a one-element list.
pub fn unwrap_object_array(v: Value) -> Value {
    match v {
        Value::Tuple(mut t) if t.len() == 5 => match t.pop() {
            Some(Value::List(mut items)) if items.len() == 1 => items.pop().unwrap_or(Value::None),
            Some(other) => other,
            None => Value::None,
        },
        other => other,
    }
}

/// The value of key `key` of a pickled dict.
pub fn get<'a>(d: &'a std::collections::BTreeMap<HashableValue, Value>, key: &str) -> Option<&'a Value> {
    d.get(&HashableValue::String(key.to_string()))
}

/// Numbers of a list or tuple (floats, ints, bools), or of a pickled numpy array of float64,
/// float32 or one-byte (bool, u8) elements.
pub fn floats(v: &Value) -> Option<Vec<Real>> {
    match v {
        Value::List(items) | Value::Tuple(items)
            if items.iter().all(|x| matches!(x, Value::F64(_) | Value::I64(_) | Value::Bool(_))) =>
        {
            Some(
                items
                    .iter()
                    .map(|x| match x {
                        Value::F64(f) => *f,
                        Value::I64(i) => *i as Real,
                        Value::Bool(b) => Real::from(u8::from(*b)),
                        _ => 0.0,
                    })
                    .collect(),
            )
        }
        // numpy ndarray state: (1, shape, dtype_state, fortran, raw bytes)
        Value::Tuple(t) if t.len() == 5 => {
            let Value::Tuple(shape) = &t[1] else { return None };
            let n: i64 = shape.iter().map(|s| if let Value::I64(k) = s { *k } else { -1 }).product();
            let Value::Bytes(raw) = &t[4] else { return floats(&t[4]) };
            let big =
                matches!(&t[2], Value::Tuple(d) if matches!(d.get(1), Some(Value::String(s)) if s == ">"));
            let n = usize::try_from(n).ok()?;
            let width = raw.len().checked_div(n)?;
            match width {
                8 => Some(
                    raw.chunks_exact(8)
                        .map(|c| {
                            let a: [u8; 8] = c.try_into().unwrap_or([0; 8]);
                            if big { f64::from_be_bytes(a) } else { f64::from_le_bytes(a) }
                        })
                        .collect(),
                ),
                4 => Some(
                    raw.chunks_exact(4)
                        .map(|c| {
                            let a: [u8; 4] = c.try_into().unwrap_or([0; 4]);
                            (if big { f32::from_be_bytes(a) } else { f32::from_le_bytes(a) }) as Real
                        })
                        .collect(),
                ),
                // bool (and u8) arrays: one byte an element.
                1 => Some(raw.iter().map(|&b| Real::from(b)).collect()),
                _ => None,
            }
        }
        _ => None,
    }
}
