//! A reader of Python pickles (protocols 2 to 4) for the values NumPy's `np.save` writes into an
//! object array: `None`, booleans, integers, floats, strings, bytes, tuples, lists, dicts, globals
//! and the objects `REDUCE` / `NEWOBJ` and `BUILD` make of them. Nothing is called: an object is
//! kept as its callable, arguments and state, for the caller to recognise (a NumPy array is
//! `_reconstruct` with the state `(1, shape, dtype, fortran, data)`).
//!
//! Objects are built in an arena so that memoized ones stay shared: a dict memoized when empty and
//! filled later is read back filled, as Python reads it.

use std::collections::HashMap;

/// A value of a pickle.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Py {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Py>),
    List(Vec<Py>),
    Dict(Vec<(Py, Py)>),
    /// `module.name`, not looked up.
    Global(String, String),
    /// `func(*args)`, then `BUILD` with `state` when the pickle has one.
    Object {
        func: Box<Py>,
        args: Box<Py>,
        state: Option<Box<Py>>,
    },
}

impl Py {
    /// Whether this is the global `module.name` for one of `modules`.
    pub(crate) fn is_global(&self, modules: &[&str], name: &str) -> bool {
        matches!(self, Py::Global(m, n) if n == name && modules.contains(&m.as_str()))
    }

    /// A short description of the value's kind, for error messages.
    pub(crate) fn kind(&self) -> String {
        match self {
            Py::None => "None".into(),
            Py::Bool(_) => "a bool".into(),
            Py::Int(_) => "an int".into(),
            Py::Float(_) => "a float".into(),
            Py::Str(_) => "a str".into(),
            Py::Bytes(_) => "bytes".into(),
            Py::Tuple(_) => "a tuple".into(),
            Py::List(_) => "a list".into(),
            Py::Dict(_) => "a dict".into(),
            Py::Global(m, n) => format!("the global {m}.{n}"),
            Py::Object { func, .. } => match func.as_ref() {
                Py::Global(m, n) => format!("an object made by {m}.{n}"),
                _ => "an object".into(),
            },
        }
    }
}

type Id = usize;

enum Node {
    Leaf(Py),
    Tuple(Vec<Id>),
    List(Vec<Id>),
    Dict(Vec<(Id, Id)>),
    Object { func: Id, args: Id, state: Option<Id> },
}

/// How deeply values may nest (a recursive structure ends here instead of overflowing the stack).
const MAX_DEPTH: usize = 64;

/// Reads one pickle from `bytes` (which must end at its `STOP`).
pub(crate) fn load(bytes: &[u8]) -> Result<Py, String> {
    let mut vm =
        Vm { bytes, at: 0, arena: Vec::new(), stack: Vec::new(), marks: Vec::new(), memo: HashMap::new() };
    let root = vm.run()?;
    if vm.at != bytes.len() {
        return Err(format!("{} bytes after the pickle's end", bytes.len() - vm.at));
    }
    vm.value(root, 0)
}

struct Vm<'a> {
    bytes: &'a [u8],
    at: usize,
    arena: Vec<Node>,
    stack: Vec<Id>,
    marks: Vec<usize>,
    memo: HashMap<u32, Id>,
}

impl Vm<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or_else(|| {
            format!(
                "the pickle ends inside a value (byte {} of {}, {n} more wanted)",
                self.at,
                self.bytes.len()
            )
        })?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }

    fn le<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let mut b = [0; N];
        b.copy_from_slice(self.take(N)?);
        Ok(b)
    }

    fn len32(&mut self) -> Result<usize, String> {
        Ok(u32::from_le_bytes(self.le()?) as usize)
    }

    fn len64(&mut self) -> Result<usize, String> {
        usize::try_from(u64::from_le_bytes(self.le()?))
            .map_err(|_| "a length beyond this machine's".to_string())
    }

    fn line(&mut self) -> Result<String, String> {
        let rest = &self.bytes[self.at..];
        let n = rest.iter().position(|&b| b == b'\n').ok_or("a GLOBAL without its newline")?;
        let s = std::str::from_utf8(&rest[..n]).map_err(|_| "a GLOBAL name that is not UTF-8")?.to_string();
        self.at += n + 1;
        Ok(s)
    }

    fn text(&mut self, n: usize) -> Result<String, String> {
        let at = self.at;
        String::from_utf8(self.take(n)?.to_vec())
            .map_err(|_| format!("a string at byte {at} that is not UTF-8"))
    }

    fn push(&mut self, node: Node) {
        self.arena.push(node);
        self.stack.push(self.arena.len() - 1);
    }

    fn leaf(&mut self, py: Py) {
        self.push(Node::Leaf(py));
    }

    fn pop(&mut self) -> Result<Id, String> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(format!("an opcode at byte {} wants a value the stack does not hold", self.at - 1));
        }
        Ok(self.stack.pop().expect("checked above"))
    }

    fn top(&mut self) -> Result<Id, String> {
        let id = self.pop()?;
        self.stack.push(id);
        Ok(id)
    }

    /// The values pushed since the last MARK, which is removed.
    fn since_mark(&mut self) -> Result<Vec<Id>, String> {
        let mark = self.marks.pop().ok_or_else(|| format!("no MARK before byte {}", self.at - 1))?;
        Ok(self.stack.split_off(mark))
    }

    fn pairs(items: Vec<Id>) -> Result<Vec<(Id, Id)>, String> {
        if !items.len().is_multiple_of(2) {
            return Err("a dict's items are not key-value pairs".into());
        }
        Ok(items.chunks(2).map(|c| (c[0], c[1])).collect())
    }

    fn memo_put(&mut self, key: u32) -> Result<(), String> {
        let id = self.top()?;
        self.memo.insert(key, id);
        Ok(())
    }

    fn memo_get(&mut self, key: u32) -> Result<(), String> {
        let id =
            *self.memo.get(&key).ok_or_else(|| format!("memo entry {key} is read before it is written"))?;
        self.stack.push(id);
        Ok(())
    }

    fn run(&mut self) -> Result<Id, String> {
        loop {
            let at = self.at;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let p = self.u8()?;
                    if !(2..=5).contains(&p) {
                        return Err(format!("pickle protocol {p}; this reader takes 2 to 5"));
                    }
                }
                0x95 => {
                    self.len64()?; // FRAME: a hint only
                }
                b'.' => {
                    let root = self.pop()?;
                    return Ok(root);
                }
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.since_mark()?;
                }
                b'2' => {
                    let id = self.top()?;
                    self.stack.push(id);
                }
                b'N' => self.leaf(Py::None),
                0x88 => self.leaf(Py::Bool(true)),
                0x89 => self.leaf(Py::Bool(false)),
                b'J' => {
                    let v = i32::from_le_bytes(self.le()?);
                    self.leaf(Py::Int(v.into()));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.leaf(Py::Int(v.into()));
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.le()?);
                    self.leaf(Py::Int(v.into()));
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    if n > 8 {
                        return Err(format!("an integer of {n} bytes at byte {at}; at most 8 are read"));
                    }
                    let b = self.take(n)?;
                    let negative = b.last().is_some_and(|&x| x & 0x80 != 0);
                    let mut full = if negative { [0xff; 8] } else { [0; 8] };
                    full[..n].copy_from_slice(b);
                    self.leaf(Py::Int(i64::from_le_bytes(full)));
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.le()?);
                    self.leaf(Py::Float(v));
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.len32()?,
                        0x8c => self.u8()? as usize,
                        _ => self.len64()?,
                    };
                    let s = self.text(n)?;
                    self.leaf(Py::Str(s));
                }
                b'B' | b'C' | 0x8e => {
                    let n = match op {
                        b'B' => self.len32()?,
                        b'C' => self.u8()? as usize,
                        _ => self.len64()?,
                    };
                    let b = self.take(n)?.to_vec();
                    self.leaf(Py::Bytes(b));
                }
                b')' => self.push(Node::Tuple(Vec::new())),
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(Node::Tuple(items));
                }
                b't' => {
                    let items = self.since_mark()?;
                    self.push(Node::Tuple(items));
                }
                b']' => self.push(Node::List(Vec::new())),
                b'l' => {
                    let items = self.since_mark()?;
                    self.push(Node::List(items));
                }
                b'}' => self.push(Node::Dict(Vec::new())),
                b'd' => {
                    let items = Self::pairs(self.since_mark()?)?;
                    self.push(Node::Dict(items));
                }
                b'a' | b'e' => {
                    let items = if op == b'a' { vec![self.pop()?] } else { self.since_mark()? };
                    let list = self.top()?;
                    match &mut self.arena[list] {
                        Node::List(l) => l.extend(items),
                        _ => return Err(format!("APPEND at byte {at} to something that is not a list")),
                    }
                }
                b's' | b'u' => {
                    let items = if op == b's' {
                        let v = self.pop()?;
                        let k = self.pop()?;
                        vec![(k, v)]
                    } else {
                        Self::pairs(self.since_mark()?)?
                    };
                    let dict = self.top()?;
                    match &mut self.arena[dict] {
                        Node::Dict(d) => d.extend(items),
                        _ => return Err(format!("SETITEM at byte {at} on something that is not a dict")),
                    }
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.leaf(Py::Global(module, name));
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (&self.arena[module], &self.arena[name]) {
                        (Node::Leaf(Py::Str(m)), Node::Leaf(Py::Str(n))) => {
                            let g = Py::Global(m.clone(), n.clone());
                            self.leaf(g);
                        }
                        _ => return Err(format!("STACK_GLOBAL at byte {at} without two strings")),
                    }
                }
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let func = self.pop()?;
                    self.push(Node::Object { func, args, state: None });
                }
                b'b' => {
                    let state = self.pop()?;
                    let obj = self.top()?;
                    match &mut self.arena[obj] {
                        Node::Object { state: s, .. } => *s = Some(state),
                        _ => return Err(format!("BUILD at byte {at} on something that is not an object")),
                    }
                }
                b'q' => {
                    let k = self.u8()?;
                    self.memo_put(k.into())?;
                }
                b'r' => {
                    let k = u32::from_le_bytes(self.le()?);
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = u32::try_from(self.memo.len()).map_err(|_| "too many memo entries")?;
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = self.u8()?;
                    self.memo_get(k.into())?;
                }
                b'j' => {
                    let k = u32::from_le_bytes(self.le()?);
                    self.memo_get(k)?;
                }
                other => {
                    return Err(format!(
                        "pickle opcode 0x{other:02x} at byte {at} is not one NumPy writes for a dict of values"
                    ));
                }
            }
        }
    }

    fn value(&self, id: Id, depth: usize) -> Result<Py, String> {
        if depth > MAX_DEPTH {
            return Err(format!("values nested more than {MAX_DEPTH} deep (or a recursive structure)"));
        }
        let all = |ids: &[Id]| ids.iter().map(|&i| self.value(i, depth + 1)).collect::<Result<Vec<_>, _>>();
        Ok(match &self.arena[id] {
            Node::Leaf(p) => p.clone(),
            Node::Tuple(items) => Py::Tuple(all(items)?),
            Node::List(items) => Py::List(all(items)?),
            Node::Dict(items) => Py::Dict(
                items
                    .iter()
                    .map(|&(k, v)| Ok((self.value(k, depth + 1)?, self.value(v, depth + 1)?)))
                    .collect::<Result<_, String>>()?,
            ),
            Node::Object { func, args, state } => Py::Object {
                func: Box::new(self.value(*func, depth + 1)?),
                args: Box::new(self.value(*args, depth + 1)?),
                state: state.map(|s| self.value(s, depth + 1)).transpose()?.map(Box::new),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memoized_dict_is_read_back_filled() {
        // }  q\0  (  X"a"  K\x01  u  h\0  \x86  .  : (d, d) with d = {"a": 1} filled after memoizing
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'('];
        p.extend([b'X', 1, 0, 0, 0, b'a', b'K', 1, b'u', b'h', 0, 0x86, b'.']);
        let d = Py::Dict(vec![(Py::Str("a".into()), Py::Int(1))]);
        assert_eq!(load(&p).expect("reads"), Py::Tuple(vec![d.clone(), d]));
    }

    #[test]
    fn truncated_and_unknown_input_are_errors_that_say_where() {
        let e = load(&[0x80, 3, b'X', 9, 0, 0, 0, b'a']).expect_err("truncated");
        assert!(e.contains("ends inside a value"), "{e}");
        let e = load(&[0x80, 3, b'i', b'.']).expect_err("INST");
        assert!(e.contains("0x69 at byte 2"), "{e}");
        let e = load(&[0x80, 3, b'a', b'.']).expect_err("empty stack");
        assert!(e.contains("byte 2"), "{e}");
        let e = load(&[0x80, 3, b'N', b'.', b'N']).expect_err("trailing");
        assert!(e.contains("after the pickle's end"), "{e}");
        let e = load(&[0x80, 3, b'h', 7, b'.']).expect_err("memo");
        assert!(e.contains("memo entry 7"), "{e}");
    }

    #[test]
    fn negative_and_wide_integers() {
        assert_eq!(load(&[0x80, 2, 0x8a, 2, 0x00, 0xff, b'.']).expect("long1"), Py::Int(-256));
        assert_eq!(load(&[0x80, 2, b'J', 0xff, 0xff, 0xff, 0xff, b'.']).expect("binint"), Py::Int(-1));
        let mut big = vec![0x80, 2, 0x8a, 8];
        big.extend(i64::MAX.to_le_bytes());
        big.push(b'.');
        assert_eq!(load(&big).expect("8 bytes"), Py::Int(i64::MAX));
    }
}
