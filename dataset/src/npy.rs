//! NumPy `.npy` files holding one dict, as `np.save(path, {...})` writes them and
//! `np.load(path, allow_pickle=True).item()` reads them (DexGraspBench's per-grasp records).
//!
//! Such a file is a 0-d array of dtype object: the NPY header, then the array pickled (protocol
//! 3). The pickle is written here opcode by opcode: the array is rebuilt by
//! `numpy.core.multiarray._reconstruct` (the name NumPy 1 and 2 both load), its one element is a
//! dict of strings, numbers, lists of strings and 1-d float64 arrays.

use std::path::Path;

use crate::FileError;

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
    /// A 1-d `float64` array.
    Array(Vec<f64>),
}

/// Writes `entries` as one dict in an `.npy` file at `path` (atomically).
pub fn write_npy_dict(path: &Path, entries: &[(&str, NpyValue)]) -> Result<(), FileError> {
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

    fn f64_array(&mut self, values: &[f64]) {
        self.array_head();
        self.int(values.len() as i64);
        self.op(b'\x85'); // the shape (n,)
        // The head's MARK is below the shape; the shape goes in before the dtype.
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
                NpyValue::Array(values) => self.f64_array(values),
            }
        }
        self.op(b'u'); // SETITEMS
    }
}
