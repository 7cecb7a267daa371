//! NumPy `.npy` files holding one dict, as `np.save(path, {...})` writes them and
//! `np.load(path, allow_pickle=True).item()` reads them (DexGraspBench's per-grasp records).
//!
//! Such a file is a 0-d array of dtype object: the NPY header, then the array pickled (NumPy
//! writes protocol 3 or 4). The pickle is written here opcode by opcode (protocol 3): the array is
//! rebuilt by `numpy.core.multiarray._reconstruct` (the name NumPy 1 and 2 both load), its one
//! element is a dict of strings, numbers, lists of strings and 1-d float64 arrays. It is read
//! back by [`read_npy_dict`], which also takes what NumPy itself writes there: numeric arrays of
//! any shape and byte order, NumPy scalars, lists.

use std::collections::BTreeMap;
use std::path::Path;

use crate::FileError;
use crate::pickle::Py;

/// A value of an `.npy` dict.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyValue {
    /// A Python `str`.
    Str(String),
    /// A Python `float`.
    Float(f64),
    /// A Python `int`.
    Int(i64),
    /// A Python `bool`, or `None`.
    Bool(Option<bool>),
    /// A list of `str`.
    Strs(Vec<String>),
    /// A 1-d `float64` array (read: any 1-d numeric array, or a list of numbers, as `f64`).
    Array(Vec<f64>),
    /// Read only: a numeric array of another rank than 1, its values in C order as `f64`.
    NdArray {
        /// The array's shape.
        shape: Vec<usize>,
        /// The values, row-major.
        data: Vec<f64>,
    },
    /// Read only: a value of another kind, described (`a dict`, `an object made by …`).
    Other(String),
}

impl NpyValue {
    /// What kind of value this is, for messages.
    pub fn kind(&self) -> String {
        match self {
            NpyValue::Str(_) => "a str".into(),
            NpyValue::Float(_) => "a float".into(),
            NpyValue::Int(_) => "an int".into(),
            NpyValue::Bool(Some(_)) => "a bool".into(),
            NpyValue::Bool(None) => "None".into(),
            NpyValue::Strs(_) => "a list of str".into(),
            NpyValue::Array(v) => format!("an array of {} numbers", v.len()),
            NpyValue::NdArray { shape, .. } => format!("an array of shape {shape:?}"),
            NpyValue::Other(kind) => kind.clone(),
        }
    }
}

/// Writes `entries` as one dict in an `.npy` file at `path` (atomically).
/// Every value but [`NpyValue::Other`] (which says what was read, not the value) is written.
pub fn write_npy_dict(path: &Path, entries: &[(&str, NpyValue)]) -> Result<(), FileError> {
    if let Some((key, v)) = entries.iter().find(|(_, v)| matches!(v, NpyValue::Other(_))) {
        return Err(FileError::Record {
            path: path.to_owned(),
            message: format!("`{key}` holds {}, which can be read but not written", v.kind()),
        });
    }
    let mut p = Pickle::default();
    p.op(0x80); // PROTO 3
    p.op(3);
    p.array_head();
    p.op(b')'); // EMPTY_TUPLE: the shape ()
    p.dtype("O8", '|', 63);
    p.op(b'\x89'); // NEWFALSE: C order
    p.op(b']'); // EMPTY_LIST: the array's one element
    p.dict(entries);
    p.op(b'a'); // APPEND
    p.op(b't'); // TUPLE: the state (1, (), dtype, False, [dict])
    p.op(b'b'); // BUILD
    p.op(b'.'); // STOP
    let header = header("|O", "()");
    let mut bytes = header;
    bytes.extend_from_slice(&p.bytes);
    crate::store::write_whole(path, &bytes).map_err(|source| FileError::Io { path: path.to_owned(), source })
}

/// The largest record read, bytes: a grasp record is a few kilobytes.
const MAX_RECORD_BYTES: u64 = 64 << 20;

/// Reads the dict an `.npy` file at `path` holds (see the module's doc), by key.
pub fn read_npy_dict(path: &Path) -> Result<BTreeMap<String, NpyValue>, FileError> {
    let bad = |message: String| FileError::Record { path: path.to_owned(), message };
    let io = |source| FileError::Io { path: path.to_owned(), source };
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > MAX_RECORD_BYTES {
        return Err(bad(format!("{len} bytes; a record is read up to {MAX_RECORD_BYTES}")));
    }
    let bytes = std::fs::read(path).map_err(io)?;
    let pickle = npy_payload(&bytes).map_err(bad)?;
    let array = crate::pickle::load(pickle).map_err(|e| bad(format!("its pickle: {e}")))?;
    let dict = match array_of(&array).map_err(&bad)? {
        Array { elements: Elements::Objects(items), shape, .. } if shape.is_empty() && items.len() == 1 => {
            items.into_iter().next().expect("one element")
        }
        a => return Err(bad(format!("holds {}, not one dict", a.describe()))),
    };
    let Py::Dict(entries) = dict else {
        return Err(bad(format!("holds {}, not a dict", dict.kind())));
    };
    let mut out = BTreeMap::new();
    for (k, v) in entries {
        let Py::Str(key) = k else {
            return Err(bad(format!("the dict has a key that is {}, not a str", k.kind())));
        };
        let value = convert(&v).map_err(|e| bad(format!("`{key}`: {e}")))?;
        out.insert(key, value);
    }
    Ok(out)
}

/// The pickle after an NPY header that describes a 0-d object array.
fn npy_payload(bytes: &[u8]) -> Result<&[u8], String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a NumPy .npy file (no \\x93NUMPY magic)".into());
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 if bytes.len() >= 12 => {
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(format!("NPY format version {v}, this reader takes 1 to 3")),
    };
    let header =
        bytes.get(start..start.saturating_add(len)).ok_or("the NPY header runs past the end of the file")?;
    let header = String::from_utf8_lossy(header);
    let descr = header_field(&header, "descr").ok_or("the NPY header has no descr")?;
    if descr != "'|O'" {
        return Err(format!("holds an array of {descr}, not a pickled object (a dict)"));
    }
    Ok(&bytes[start + len..])
}

/// The text of `key`'s value in an NPY header dict (up to the next comma at depth 0).
fn header_field<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}':"))? + key.len() + 3;
    let rest = header[at..].trim_start();
    let mut depth = 0;
    for (i, c) in rest.char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth == 0 => return Some(rest[..i].trim()),
            _ => {}
        }
    }
    None
}

/// The modules NumPy 1 and NumPy 2 name its array functions by.
const MULTIARRAY: [&str; 2] = ["numpy.core.multiarray", "numpy._core.multiarray"];

/// A NumPy dtype: kind (`f`, `i`, `u`, `b`, `U`, `O`, …), item size in bytes, byte order.
#[derive(Debug)]
struct Dtype {
    kind: char,
    size: usize,
    big_endian: bool,
}

enum Elements {
    Numbers(Vec<f64>),
    Objects(Vec<Py>),
}

struct Array {
    shape: Vec<usize>,
    dtype: Dtype,
    elements: Elements,
}

impl Array {
    fn describe(&self) -> String {
        format!("an array of shape {:?} and dtype {}{}", self.shape, self.dtype.kind, self.dtype.size)
    }
}

fn dtype_of(py: &Py) -> Result<Dtype, String> {
    let Py::Object { func, args, state } = py else {
        return Err(format!("a dtype that is {}", py.kind()));
    };
    if !func.is_global(&["numpy"], "dtype") {
        return Err(format!("a dtype that is {}", py.kind()));
    }
    let Py::Tuple(args) = args.as_ref() else { return Err("a dtype without arguments".into()) };
    let Some(Py::Str(name)) = args.first() else { return Err("a dtype without a name".into()) };
    let kind = name.chars().next().ok_or("a dtype with an empty name")?;
    let size: usize = name[kind.len_utf8()..].parse().map_err(|_| format!("dtype `{name}`"))?;
    let order = match state.as_deref() {
        Some(Py::Tuple(s)) => match s.get(1) {
            Some(Py::Str(o)) => o.clone(),
            _ => "|".into(),
        },
        _ => "|".into(),
    };
    let big_endian = match order.as_str() {
        ">" => true,
        "<" | "|" => false,
        "=" => cfg!(target_endian = "big"),
        o => return Err(format!("dtype `{name}` with byte order `{o}`")),
    };
    Ok(Dtype { kind, size, big_endian })
}

/// The numbers of `data` in `dtype`, as `f64`.
fn numbers(dtype: &Dtype, data: &[u8]) -> Result<Vec<f64>, String> {
    let Dtype { kind, size, big_endian } = *dtype;
    if size == 0 || !data.len().is_multiple_of(size) {
        return Err(format!("{} data bytes for items of {size}", data.len()));
    }
    let word = |c: &[u8]| -> [u8; 8] {
        let mut b = [0u8; 8];
        let mut c = c.to_vec();
        if big_endian {
            c.reverse();
        }
        let negative = matches!(kind, 'i') && c.last().is_some_and(|&x| x & 0x80 != 0);
        if negative {
            b = [0xff; 8];
        }
        b[..c.len()].copy_from_slice(&c);
        b
    };
    data.chunks(size)
        .map(|c| match (kind, size) {
            ('f', 8) => Ok(f64::from_le_bytes(word(c))),
            ('f', 4) => Ok(f32::from_le_bytes(word(c)[..4].try_into().expect("4 bytes")).into()),
            ('i', 1 | 2 | 4 | 8) => Ok(i64::from_le_bytes(word(c)) as f64),
            ('u', 1 | 2 | 4 | 8) => Ok(u64::from_le_bytes(word(c)) as f64),
            ('b', 1) => Ok(f64::from(c[0] != 0)),
            _ => Err(format!("dtype {kind}{size} is not one this reader converts to numbers")),
        })
        .collect()
}

/// `py` as a NumPy array (`_reconstruct(ndarray, …)` built with its state).
fn array_of(py: &Py) -> Result<Array, String> {
    let Py::Object { func, state, .. } = py else {
        return Err(format!("{}, not a NumPy array", py.kind()));
    };
    if !MULTIARRAY.iter().any(|m| func.is_global(&[m], "_reconstruct")) {
        return Err(format!("{}, not a NumPy array", py.kind()));
    }
    let Some(Py::Tuple(state)) = state.as_deref() else {
        return Err("a NumPy array without its state".into());
    };
    let [_, Py::Tuple(shape), dtype, Py::Bool(fortran), data] = state.as_slice() else {
        return Err("a NumPy array whose state is not (version, shape, dtype, fortran, data)".into());
    };
    let shape: Vec<usize> = shape
        .iter()
        .map(|d| match d {
            Py::Int(n) => usize::try_from(*n).map_err(|_| format!("a dimension of {n}")),
            other => Err(format!("a dimension that is {}", other.kind())),
        })
        .collect::<Result<_, _>>()?;
    let dtype = dtype_of(dtype)?;
    let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or("an array too large")?;
    let elements = match (dtype.kind, data) {
        ('O', Py::List(items)) => Elements::Objects(items.clone()),
        (_, Py::Bytes(b)) => Elements::Numbers(c_order(&shape, *fortran, numbers(&dtype, b)?)),
        (_, other) => return Err(format!("a NumPy array whose data is {}", other.kind())),
    };
    let n = match &elements {
        Elements::Numbers(v) => v.len(),
        Elements::Objects(v) => v.len(),
    };
    if n != count {
        return Err(format!("a NumPy array of shape {shape:?} with {n} elements"));
    }
    Ok(Array { shape, dtype, elements })
}

/// Values of an array of `shape` in C (row-major) order; `fortran` says they are column-major.
fn c_order(shape: &[usize], fortran: bool, values: Vec<f64>) -> Vec<f64> {
    if !fortran || shape.len() < 2 {
        return values;
    }
    let n = values.len();
    let mut out = vec![0.0; n];
    let mut index = vec![0usize; shape.len()];
    for slot in out.iter_mut() {
        // `index` walks C order; its column-major offset is where the value lies.
        let mut offset = 0;
        let mut stride = 1;
        for (i, &d) in index.iter().zip(shape) {
            offset += i * stride;
            stride *= d;
        }
        *slot = values[offset];
        for k in (0..shape.len()).rev() {
            index[k] += 1;
            if index[k] < shape[k] {
                break;
            }
            index[k] = 0;
        }
    }
    out
}

/// A NumPy scalar: `scalar(dtype, bytes)`.
fn scalar(py: &Py) -> Option<Result<NpyValue, String>> {
    let Py::Object { func, args, .. } = py else { return None };
    if !MULTIARRAY.iter().any(|m| func.is_global(&[m], "scalar")) {
        return None;
    }
    let Py::Tuple(args) = args.as_ref() else { return Some(Err("a NumPy scalar without arguments".into())) };
    let [dtype, Py::Bytes(data), ..] = args.as_slice() else {
        return Some(Err("a NumPy scalar that is not (dtype, bytes)".into()));
    };
    Some(dtype_of(dtype).and_then(|d| match d.kind {
        'U' => {
            let chars: Result<String, String> = data
                .chunks(4)
                .map(|c| {
                    let mut b = [0u8; 4];
                    b[..c.len()].copy_from_slice(c);
                    let u = if d.big_endian { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) };
                    char::from_u32(u).ok_or_else(|| format!("a str scalar with the code point {u}"))
                })
                .collect();
            Ok(NpyValue::Str(chars?.trim_end_matches('\0').to_string()))
        }
        'b' => Ok(NpyValue::Bool(Some(data.first().is_some_and(|&b| b != 0)))),
        'i' | 'u' => Ok(NpyValue::Int(numbers(&d, data)?.first().copied().unwrap_or(0.0) as i64)),
        _ => numbers(&d, data)?.first().map(|&v| NpyValue::Float(v)).ok_or_else(|| "an empty scalar".into()),
    }))
}

fn convert(py: &Py) -> Result<NpyValue, String> {
    if let Some(s) = scalar(py) {
        return s;
    }
    Ok(match py {
        Py::Str(s) => NpyValue::Str(s.clone()),
        Py::Float(v) => NpyValue::Float(*v),
        Py::Int(v) => NpyValue::Int(*v),
        Py::Bool(b) => NpyValue::Bool(Some(*b)),
        Py::None => NpyValue::Bool(None),
        Py::List(items) | Py::Tuple(items) => {
            let strs: Vec<String> = items
                .iter()
                .filter_map(|i| if let Py::Str(s) = i { Some(s.clone()) } else { None })
                .collect();
            let nums: Vec<f64> = items
                .iter()
                .filter_map(|i| match i {
                    Py::Float(v) => Some(*v),
                    Py::Int(v) => Some(*v as f64),
                    _ => None,
                })
                .collect();
            if !items.is_empty() && strs.len() == items.len() {
                NpyValue::Strs(strs)
            } else if nums.len() == items.len() {
                NpyValue::Array(nums)
            } else {
                NpyValue::Other(py.kind())
            }
        }
        Py::Object { .. } => match array_of(py) {
            Ok(Array { shape, elements: Elements::Numbers(data), .. }) => match shape.len() {
                0 => NpyValue::Float(data[0]),
                1 => NpyValue::Array(data),
                _ => NpyValue::NdArray { shape, data },
            },
            Ok(a) => NpyValue::Other(a.describe()),
            Err(_) => NpyValue::Other(py.kind()),
        },
        other => NpyValue::Other(other.kind()),
    })
}

/// The NPY 1.0 header of an array of `descr` and `shape`, padded so the data starts at a
/// multiple of 64 bytes.
fn header(descr: &str, shape: &str) -> Vec<u8> {
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

#[derive(Default)]
struct Pickle {
    bytes: Vec<u8>,
}

impl Pickle {
    fn op(&mut self, code: u8) {
        self.bytes.push(code);
    }

    fn global(&mut self, module: &str, name: &str) {
        self.bytes.push(b'c');
        self.bytes.extend_from_slice(format!("{module}\n{name}\n").as_bytes());
    }

    fn str(&mut self, s: &str) {
        self.bytes.push(b'X'); // BINUNICODE
        self.bytes.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.bytes.extend_from_slice(s.as_bytes());
    }

    fn int(&mut self, v: i64) {
        match i32::try_from(v) {
            Ok(v) => {
                self.bytes.push(b'J'); // BININT
                self.bytes.extend_from_slice(&v.to_le_bytes());
            }
            Err(_) => {
                self.bytes.push(b'\x8a'); // LONG1
                self.bytes.push(8);
                self.bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
    }

    fn float(&mut self, v: f64) {
        self.bytes.push(b'G'); // BINFLOAT, big-endian
        self.bytes.extend_from_slice(&v.to_be_bytes());
    }

    fn binbytes(&mut self, b: &[u8]) {
        self.bytes.push(b'B'); // BINBYTES
        self.bytes.extend_from_slice(&(b.len() as u32).to_le_bytes());
        self.bytes.extend_from_slice(b);
    }

    /// `_reconstruct(ndarray, (0,), b'b')`, then MARK and the state's version 1 and shape:
    /// the caller pushes dtype, order and data, then TUPLE and BUILD.
    fn array_head(&mut self) {
        self.global("numpy.core.multiarray", "_reconstruct");
        self.global("numpy", "ndarray");
        self.int(0);
        self.op(b'\x85'); // TUPLE1
        self.binbytes(b"b");
        self.op(b'\x87'); // TUPLE3
        self.op(b'R'); // REDUCE
        self.op(b'('); // MARK
        self.int(1);
    }

    /// A NumPy dtype `dtype(name, False, True)` with its state `(3, order, None, None, None, -1,
    /// -1, flags)`.
    fn dtype(&mut self, name: &str, order: char, flags: i64) {
        self.global("numpy", "dtype");
        self.str(name);
        self.op(b'\x89'); // NEWFALSE
        self.op(b'\x88'); // NEWTRUE
        self.op(b'\x87');
        self.op(b'R');
        self.op(b'(');
        self.int(3);
        self.str(&order.to_string());
        self.op(b'N');
        self.op(b'N');
        self.op(b'N');
        self.int(-1);
        self.int(-1);
        self.int(flags);
        self.op(b't');
        self.op(b'b');
    }

    fn f64_array(&mut self, shape: &[usize], values: &[f64]) {
        self.array_head();
        self.op(b'(');
        for &d in shape {
            self.int(d as i64);
        }
        self.op(b't'); // the shape
        self.dtype("f8", '<', 0);
        self.op(b'\x89');
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.binbytes(&data);
        self.op(b't');
        self.op(b'b');
    }

    fn dict(&mut self, entries: &[(&str, NpyValue)]) {
        self.op(b'}'); // EMPTY_DICT
        self.op(b'(');
        for (key, value) in entries {
            self.str(key);
            match value {
                NpyValue::Str(s) => self.str(s),
                NpyValue::Float(v) => self.float(*v),
                NpyValue::Int(v) => self.int(*v),
                NpyValue::Bool(Some(true)) => self.op(b'\x88'),
                NpyValue::Bool(Some(false)) => self.op(b'\x89'),
                NpyValue::Bool(None) => self.op(b'N'),
                NpyValue::Strs(list) => {
                    self.op(b']');
                    self.op(b'(');
                    for s in list {
                        self.str(s);
                    }
                    self.op(b'e'); // APPENDS
                }
                NpyValue::Array(values) => self.f64_array(&[values.len()], values),
                NpyValue::NdArray { shape, data } => self.f64_array(shape, data),
                NpyValue::Other(_) => self.op(b'N'), // refused by write_npy_dict
            }
        }
        self.op(b'u'); // SETITEMS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_is_written_reads_back() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.npy");
        let entries = vec![
            ("s", NpyValue::Str("convex_piece_0.obj".into())),
            ("f", NpyValue::Float(-0.1)),
            ("i", NpyValue::Int(1 << 40)),
            ("n", NpyValue::Int(-7)),
            ("t", NpyValue::Bool(Some(true))),
            ("none", NpyValue::Bool(None)),
            ("names", NpyValue::Strs(vec!["rh_FFJ4".into(), "rh_THJ1".into()])),
            ("q", NpyValue::Array(vec![0.5, -1e-300, f64::MAX, 3.0])),
            ("m", NpyValue::NdArray { shape: vec![2, 3], data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] }),
        ];
        write_npy_dict(&path, &entries).expect("write");
        let read = read_npy_dict(&path).expect("read");
        let want: BTreeMap<String, NpyValue> = entries.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
        assert_eq!(read, want);
    }

    #[test]
    fn fortran_arrays_come_back_in_c_order() {
        // [[1, 2, 3], [4, 5, 6]] stored column-major: 1 4 2 5 3 6.
        let v = c_order(&[2, 3], true, vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
        assert_eq!(v, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn other_files_are_refused_with_the_reason() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("plain.npy");
        std::fs::write(&path, b"not numpy at all").expect("write");
        let e = read_npy_dict(&path).expect_err("not npy").to_string();
        assert!(e.contains("plain.npy") && e.contains("magic"), "{e}");
        let mut float_array = header("<f8", "(1,)");
        float_array.extend(1.0f64.to_le_bytes());
        std::fs::write(&path, float_array).expect("write");
        let e = read_npy_dict(&path).expect_err("an array").to_string();
        assert!(e.contains("'<f8'"), "{e}");
        let e = write_npy_dict(&path, &[("x", NpyValue::Other("a dict".into()))]).expect_err("other");
        assert!(e.to_string().contains("`x` holds a dict"), "{e}");
    }
}
