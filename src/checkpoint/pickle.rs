//! A restricted unpickler for PyTorch state dicts.
//!
//! It follows the rule of `torch.load(weights_only=True)`: a pickle may build
//! only the values a state dict is made of (numbers, strings, tuples, lists,
//! dicts) and call only the few globals that rebuild tensors and ordered
//! dicts. Every other global and every opcode that builds arbitrary objects is
//! refused by name, so no code in a checkpoint ever runs.
//!
//! It is also bounded by construction, whatever the bytes:
//! - a value fetched from the memo is shared, never copied, so a "billion
//!   laughs" pickle costs what its bytes cost;
//! - every value costs at least one opcode byte, and the pickle is at most
//!   [`MAX_PICKLE_BYTES`], so the number of objects is bounded by its size;
//! - containers nest at most [`MAX_DEPTH`] deep, which also bounds the
//!   recursion of dropping them;
//! - a list or dict can no longer change once it sits inside another value,
//!   which keeps the recorded depths true and makes cycles impossible;
//! - every length is checked against the bytes that remain before anything
//!   is allocated, and nothing indexes without a check: bad input gives a
//!   [`PickleError`], never a panic.
//!
//! Tensors stay descriptions ([`TensorRef`]): the storage they point to and
//! their size, stride and offset, all unchecked. The `.pth` reader checks them
//! against the archive, where it can name the tensor.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::rc::Rc;

use candle_core::DType;

/// Deepest nesting of tuples, lists and dicts accepted. A state dict nests 4
/// deep (root, nested state dict, tensor arguments, shape tuple).
pub const MAX_DEPTH: usize = 1000;

/// Largest pickle accepted, in bytes. The released checkpoints' pickles hold
/// 350 tensors in 62 KB; this leaves room for optimizer states beside them.
pub const MAX_PICKLE_BYTES: u64 = 16 << 20;

/// Highest pickle protocol understood (Python 3.8's default is 5).
const MAX_PROTOCOL: u8 = 5;

/// What went wrong, and where in the pickle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PickleError {
    /// Byte offset of the opcode that failed.
    pub offset: usize,
    pub kind: PickleErrorKind,
    pub message: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PickleErrorKind {
    /// The bytes are not a well-formed pickle.
    Corrupt,
    /// Well-formed, but it asks for something a state dict never needs.
    Refused,
    /// Well-formed, but past one of this module's limits.
    TooLarge,
}

impl std::fmt::Display for PickleError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} (at byte {} of the pickle)",
            self.message, self.offset
        )
    }
}

impl std::error::Error for PickleError {}

/// The storage classes of `torch` (`torch.FloatStorage` and so on).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StorageType {
    Float,
    Double,
    Half,
    BFloat16,
    Long,
    Int,
    Short,
    Char,
    Byte,
    Bool,
}

impl StorageType {
    const ALL: [StorageType; 10] = [
        StorageType::Float,
        StorageType::Double,
        StorageType::Half,
        StorageType::BFloat16,
        StorageType::Long,
        StorageType::Int,
        StorageType::Short,
        StorageType::Char,
        StorageType::Byte,
        StorageType::Bool,
    ];

    /// The class name in `torch`, e.g. `FloatStorage`.
    pub fn class_name(self) -> &'static str {
        match self {
            StorageType::Float => "FloatStorage",
            StorageType::Double => "DoubleStorage",
            StorageType::Half => "HalfStorage",
            StorageType::BFloat16 => "BFloat16Storage",
            StorageType::Long => "LongStorage",
            StorageType::Int => "IntStorage",
            StorageType::Short => "ShortStorage",
            StorageType::Char => "CharStorage",
            StorageType::Byte => "ByteStorage",
            StorageType::Bool => "BoolStorage",
        }
    }

    /// Bytes per element in the archive.
    pub fn element_size(self) -> usize {
        match self {
            StorageType::Double | StorageType::Long => 8,
            StorageType::Float | StorageType::Int => 4,
            StorageType::Half | StorageType::BFloat16 | StorageType::Short => 2,
            StorageType::Char | StorageType::Byte | StorageType::Bool => 1,
        }
    }

    /// The candle dtype holding these elements unchanged; `None` for int8,
    /// which candle lacks. Bools become u8 0/1, as their bytes are.
    pub fn dtype(self) -> Option<DType> {
        match self {
            StorageType::Float => Some(DType::F32),
            StorageType::Double => Some(DType::F64),
            StorageType::Half => Some(DType::F16),
            StorageType::BFloat16 => Some(DType::BF16),
            StorageType::Long => Some(DType::I64),
            StorageType::Int => Some(DType::I32),
            StorageType::Short => Some(DType::I16),
            StorageType::Byte | StorageType::Bool => Some(DType::U8),
            StorageType::Char => None,
        }
    }
}

/// The globals a state dict may name: those of torch's weights-only
/// unpickler that rebuild tensors, parameters and ordered dicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Global {
    OrderedDict,
    RebuildTensorV2,
    RebuildParameter,
    RebuildParameterWithState,
    Storage(StorageType),
}

impl Global {
    fn find(module: &str, name: &str) -> Option<Global> {
        match (module, name) {
            ("collections", "OrderedDict") => Some(Global::OrderedDict),
            ("torch._utils", "_rebuild_tensor_v2") => Some(Global::RebuildTensorV2),
            ("torch._utils", "_rebuild_parameter") => Some(Global::RebuildParameter),
            ("torch._utils", "_rebuild_parameter_with_state") => {
                Some(Global::RebuildParameterWithState)
            }
            ("torch", class) => StorageType::ALL
                .into_iter()
                .find(|s| s.class_name() == class)
                .map(Global::Storage),
            _ => None,
        }
    }
}

/// A storage named by a persistent id: `("storage", torch.FloatStorage, key,
/// location, numel)`. Its bytes are the archive entry `data/{key}`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Storage {
    pub kind: StorageType,
    pub key: String,
    pub numel: i64,
}

/// A tensor as `_rebuild_tensor_v2` describes it. Nothing here is checked yet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorRef {
    pub storage: Rc<Storage>,
    pub offset: i64,
    pub size: Vec<i64>,
    pub stride: Vec<i64>,
}

/// A tuple, list or dict with its nesting depth (1 + the deepest item).
#[derive(Debug)]
pub struct Container<T> {
    items: RefCell<T>,
    depth: Cell<usize>,
    /// Set once the container is inside another value: from then on it is frozen.
    nested: Cell<bool>,
}

impl<T> Container<T> {
    fn new(items: T, depth: usize) -> Rc<Self> {
        Rc::new(Container {
            items: RefCell::new(items),
            depth: Cell::new(depth),
            nested: Cell::new(false),
        })
    }

    /// The items, read-only.
    pub fn items(&self) -> std::cell::Ref<'_, T> {
        self.items.borrow()
    }
}

pub type List = Container<Vec<Value>>;
pub type Dict = Container<Vec<(Value, Value)>>;

/// A value a state-dict pickle can build.
#[derive(Debug, Clone)]
// Bools, floats and bytes are held as the pickle gave them, though only
// their kind is read.
#[allow(dead_code)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(Rc<str>),
    Bytes(Rc<[u8]>),
    Tuple(Rc<List>),
    List(Rc<List>),
    Dict(Rc<Dict>),
    Global(Global),
    Storage(Rc<Storage>),
    Tensor(Rc<TensorRef>),
}

impl Value {
    fn depth(&self) -> usize {
        match self {
            Value::Tuple(c) | Value::List(c) => c.depth.get(),
            Value::Dict(c) => c.depth.get(),
            _ => 0,
        }
    }

    /// Freezes a container that becomes an item of another value.
    fn mark_nested(&self) {
        match self {
            Value::Tuple(c) | Value::List(c) => c.nested.set(true),
            Value::Dict(c) => c.nested.set(true),
            _ => {}
        }
    }

    /// Python's type name, for messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::Tuple(_) => "tuple",
            Value::List(_) => "list",
            Value::Dict(_) => "dict",
            Value::Global(_) => "global",
            Value::Storage(_) => "storage",
            Value::Tensor(_) => "tensor",
        }
    }

    /// The string, if this is one.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }
}

/// Parses a whole pickle into the value its STOP returns.
pub fn parse(data: &[u8]) -> Result<Value, PickleError> {
    let mut machine = Machine {
        data,
        pos: 0,
        op_at: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
    };
    if data.len() as u64 > MAX_PICKLE_BYTES {
        return Err(machine.error(
            PickleErrorKind::TooLarge,
            format!(
                "the pickle is {} bytes, more than the {MAX_PICKLE_BYTES} allowed",
                data.len()
            ),
        ));
    }
    machine.run()
}

/// The unpickling machine: a stack, a mark stack and a memo.
struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    /// Where the opcode being run starts, for errors.
    op_at: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
}

type Step<T = ()> = Result<T, PickleError>;

impl<'a> Machine<'a> {
    fn run(&mut self) -> Step<Value> {
        loop {
            self.op_at = self.pos;
            let op = self.byte()?;
            if op == b'.' {
                return self.pop();
            }
            self.step(op)?;
        }
    }

    fn step(&mut self, op: u8) -> Step {
        match op {
            0x80 => self.protocol(),
            0x95 => self.take(8).map(drop),
            b'(' => {
                self.marks.push(self.stack.len());
                Ok(())
            }
            b'0' => self.pop().map(drop),
            b'1' => self.pop_mark().map(drop),
            b'2' => {
                let top = self.top()?.clone();
                self.push(top)
            }
            b'N' => self.push(Value::None),
            0x88 => self.push(Value::Bool(true)),
            0x89 => self.push(Value::Bool(false)),
            b'J' => {
                let v = i32::from_le_bytes(self.array()?);
                self.push(Value::Int(v.into()))
            }
            b'K' => {
                let v = self.byte()?;
                self.push(Value::Int(v.into()))
            }
            b'M' => {
                let v = u16::from_le_bytes(self.array()?);
                self.push(Value::Int(v.into()))
            }
            0x8a => self.long1(),
            b'G' => {
                let v = f64::from_be_bytes(self.array()?);
                self.push(Value::Float(v))
            }
            b'X' | 0x8c | 0x8d | b'T' | b'U' => self.string(op),
            b'B' | b'C' | 0x8e => self.bytes(op),
            b')' => self.push_tuple(Vec::new()),
            0x85..=0x87 => {
                let n = usize::from(op - 0x84);
                let items = self.pop_n(n)?;
                self.push_tuple(items)
            }
            b't' => {
                let items = self.pop_mark()?;
                self.push_tuple(items)
            }
            b']' => self.push(Value::List(List::new(Vec::new(), 1))),
            b'l' => {
                let items = self.pop_mark()?;
                let list = Value::List(List::new(Vec::new(), 1));
                self.extend(&list, items)?;
                self.push(list)
            }
            b'}' => self.push(Value::Dict(Dict::new(Vec::new(), 1))),
            b'd' => {
                let items = self.pop_mark()?;
                let dict = Value::Dict(Dict::new(Vec::new(), 1));
                self.set_items(&dict, items)?;
                self.push(dict)
            }
            b'a' => {
                let item = self.pop()?;
                let list = self.top()?.clone();
                self.extend(&list, vec![item])
            }
            b'e' => {
                let items = self.pop_mark()?;
                let list = self.top()?.clone();
                self.extend(&list, items)
            }
            b's' => {
                let pair = self.pop_n(2)?;
                let dict = self.top()?.clone();
                self.set_items(&dict, pair)
            }
            b'u' => {
                let items = self.pop_mark()?;
                let dict = self.top()?.clone();
                self.set_items(&dict, items)
            }
            b'c' => self.global(),
            0x93 => self.stack_global(),
            b'R' => self.reduce(),
            b'b' => self.build(),
            b'Q' => self.persistent_id(),
            b'q' => {
                let at = self.byte()?;
                self.memoize(at.into())
            }
            b'r' => {
                let at = u32::from_le_bytes(self.array()?);
                self.memoize(at)
            }
            0x94 => {
                let at = u32::try_from(self.memo.len()).map_err(|_| {
                    self.error(PickleErrorKind::TooLarge, "the memo is full".into())
                })?;
                self.memoize(at)
            }
            b'h' => {
                let at = self.byte()?;
                self.recall(at.into())
            }
            b'j' => {
                let at = u32::from_le_bytes(self.array()?);
                self.recall(at)
            }
            other => Err(self.unknown_opcode(other)),
        }
    }

    fn error(&self, kind: PickleErrorKind, message: String) -> PickleError {
        PickleError {
            offset: self.op_at,
            kind,
            message,
        }
    }

    fn corrupt(&self, message: impl Into<String>) -> PickleError {
        self.error(PickleErrorKind::Corrupt, message.into())
    }

    fn refused(&self, message: impl Into<String>) -> PickleError {
        self.error(PickleErrorKind::Refused, message.into())
    }

    fn unknown_opcode(&self, op: u8) -> PickleError {
        match opcode_name(op) {
            Some(name) => self.refused(format!(
                "opcode {name} builds arbitrary objects, which a state dict never needs"
            )),
            None => self.corrupt(format!("unknown opcode 0x{op:02x}")),
        }
    }

    // ---- reading the bytes -------------------------------------------------

    fn take(&mut self, n: usize) -> Step<&'a [u8]> {
        let remaining = self.data.len() - self.pos;
        if n > remaining {
            return Err(self.corrupt(format!(
                "needs {n} more bytes but only {remaining} remain (truncated?)"
            )));
        }
        let data: &'a [u8] = self.data;
        let bytes = &data[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn byte(&mut self) -> Step<u8> {
        Ok(self.take(1)?[0])
    }

    fn array<const N: usize>(&mut self) -> Step<[u8; N]> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    /// A length read as `L` little-endian bytes, checked against what remains.
    fn length(&mut self, width: usize) -> Step<usize> {
        let mut raw = [0u8; 8];
        raw[..width].copy_from_slice(self.take(width)?);
        let n = u64::from_le_bytes(raw);
        usize::try_from(n)
            .ok()
            .filter(|&n| n <= self.data.len() - self.pos)
            .ok_or_else(|| {
                self.corrupt(format!(
                    "a length of {n} bytes runs past the end of the pickle"
                ))
            })
    }

    /// A newline-terminated line, as GLOBAL's module and name are written.
    fn line(&mut self) -> Step<&'a str> {
        let data: &'a [u8] = self.data;
        let rest = &data[self.pos..];
        let Some(end) = rest.iter().position(|&b| b == b'\n') else {
            return Err(self.corrupt("a GLOBAL name has no end of line"));
        };
        self.pos += end + 1;
        std::str::from_utf8(&rest[..end]).map_err(|_| self.corrupt("a GLOBAL name is not UTF-8"))
    }

    // ---- the stack ----------------------------------------------------------

    fn push(&mut self, value: Value) -> Step {
        self.stack.push(value);
        Ok(())
    }

    fn floor(&self) -> usize {
        self.marks.last().copied().unwrap_or(0)
    }

    fn pop(&mut self) -> Step<Value> {
        if self.stack.len() <= self.floor() {
            return Err(self.corrupt("stack underflow"));
        }
        self.stack
            .pop()
            .ok_or_else(|| self.corrupt("stack underflow"))
    }

    fn pop_n(&mut self, n: usize) -> Step<Vec<Value>> {
        if self.stack.len() < self.floor() + n {
            return Err(self.corrupt("stack underflow"));
        }
        Ok(self.stack.split_off(self.stack.len() - n))
    }

    fn top(&self) -> Step<&Value> {
        if self.stack.len() <= self.floor() {
            return Err(self.corrupt("stack underflow"));
        }
        self.stack
            .last()
            .ok_or_else(|| self.corrupt("stack underflow"))
    }

    fn pop_mark(&mut self) -> Step<Vec<Value>> {
        let Some(mark) = self.marks.pop() else {
            return Err(self.corrupt("no MARK to pop to"));
        };
        Ok(self.stack.split_off(mark.min(self.stack.len())))
    }

    // ---- values -------------------------------------------------------------

    fn protocol(&mut self) -> Step {
        let version = self.byte()?;
        if version > MAX_PROTOCOL {
            return Err(self.corrupt(format!("unknown pickle protocol {version}")));
        }
        Ok(())
    }

    fn long1(&mut self) -> Step {
        let n = usize::from(self.byte()?);
        let raw = self.take(n)?;
        if n > 8 {
            return Err(self.refused(format!(
                "an integer of {n} bytes is larger than any size or count in a state dict"
            )));
        }
        let negative = raw.last().is_some_and(|&b| b & 0x80 != 0);
        let mut full = if negative { [0xff; 8] } else { [0; 8] };
        full[..n].copy_from_slice(raw);
        self.push(Value::Int(i64::from_le_bytes(full)))
    }

    fn string(&mut self, op: u8) -> Step {
        let width = match op {
            0x8c | b'U' => 1,
            0x8d => 8,
            _ => 4,
        };
        let n = self.length(width)?;
        let raw = self.take(n)?;
        let text = std::str::from_utf8(raw).map_err(|_| self.corrupt("a string is not UTF-8"))?;
        let value = Value::Str(Rc::from(text));
        self.push(value)
    }

    fn bytes(&mut self, op: u8) -> Step {
        let width = match op {
            b'C' => 1,
            0x8e => 8,
            _ => 4,
        };
        let n = self.length(width)?;
        let value = Value::Bytes(Rc::from(self.take(n)?));
        self.push(value)
    }

    /// Depth of a container holding `items`; freezes the items.
    fn nest(&self, items: &[Value]) -> Step<usize> {
        let depth = 1 + items.iter().map(Value::depth).max().unwrap_or(0);
        if depth > MAX_DEPTH {
            return Err(self.error(
                PickleErrorKind::TooLarge,
                format!("values nest more than {MAX_DEPTH} deep"),
            ));
        }
        items.iter().for_each(Value::mark_nested);
        Ok(depth)
    }

    fn push_tuple(&mut self, items: Vec<Value>) -> Step {
        let depth = self.nest(&items)?;
        self.push(Value::Tuple(List::new(items, depth)))
    }

    /// The container a mutating opcode acts on: not frozen, not being put into itself.
    fn open_container<'v, T>(
        &self,
        target: &'v Rc<Container<T>>,
        items: &[Value],
    ) -> Step<&'v Rc<Container<T>>> {
        if target.nested.get() {
            return Err(self.refused(
                "the pickle changes a container after nesting it, which no state dict does",
            ));
        }
        let into_itself = items.iter().any(|v| match v {
            Value::List(c) | Value::Tuple(c) => {
                std::ptr::addr_eq(Rc::as_ptr(c), Rc::as_ptr(target))
            }
            Value::Dict(c) => std::ptr::addr_eq(Rc::as_ptr(c), Rc::as_ptr(target)),
            _ => false,
        });
        if into_itself {
            return Err(self.refused("the pickle puts a container inside itself"));
        }
        Ok(target)
    }

    fn grow<T>(&self, target: &Container<T>, items: &[Value]) -> Step {
        let depth = self.nest(items)?;
        target.depth.set(target.depth.get().max(depth));
        Ok(())
    }

    fn extend(&self, target: &Value, items: Vec<Value>) -> Step {
        let Value::List(list) = target else {
            return Err(self.corrupt(format!("APPEND to a {}", target.type_name())));
        };
        let list = self.open_container(list, &items)?;
        self.grow(list, &items)?;
        list.items.borrow_mut().extend(items);
        Ok(())
    }

    fn set_items(&self, target: &Value, items: Vec<Value>) -> Step {
        let Value::Dict(dict) = target else {
            return Err(self.corrupt(format!("SETITEM on a {}", target.type_name())));
        };
        if !items.len().is_multiple_of(2) {
            return Err(self.corrupt("SETITEMS with an odd number of values"));
        }
        let dict = self.open_container(dict, &items)?;
        self.grow(dict, &items)?;
        let mut entries = dict.items.borrow_mut();
        let mut items = items.into_iter();
        while let (Some(k), Some(v)) = (items.next(), items.next()) {
            entries.push((k, v));
        }
        Ok(())
    }

    fn memoize(&mut self, at: u32) -> Step {
        let top = self.top()?.clone();
        self.memo.insert(at, top);
        Ok(())
    }

    fn recall(&mut self, at: u32) -> Step {
        let value = self
            .memo
            .get(&at)
            .cloned()
            .ok_or_else(|| self.corrupt(format!("memo entry {at} was never stored")))?;
        self.push(value)
    }

    // ---- globals and calls -------------------------------------------------

    fn allowed(&self, module: &str, name: &str) -> Step<Value> {
        Global::find(module, name)
            .map(Value::Global)
            .ok_or_else(|| {
                self.refused(format!(
                    "refuses the global {module}.{name}: like torch.load(weights_only=True), \
                 only the tensor, parameter, storage and OrderedDict rebuilders are allowed"
                ))
            })
    }

    fn global(&mut self) -> Step {
        let module = self.line()?.to_owned();
        let name = self.line()?.to_owned();
        let value = self.allowed(&module, &name)?;
        self.push(value)
    }

    fn stack_global(&mut self) -> Step {
        let pair = self.pop_n(2)?;
        let (Some(module), Some(name)) = (pair[0].as_str(), pair[1].as_str()) else {
            return Err(self.corrupt("STACK_GLOBAL needs two strings"));
        };
        let value = self.allowed(module, name)?;
        self.push(value)
    }

    fn reduce(&mut self) -> Step {
        let args = self.pop()?;
        let callable = self.pop()?;
        let Value::Tuple(args) = args else {
            return Err(self.corrupt(format!("REDUCE with {} arguments", args.type_name())));
        };
        let Value::Global(global) = callable else {
            return Err(self.corrupt(format!("REDUCE calls a {}", callable.type_name())));
        };
        args.nested.set(true);
        let args = args.items();
        let value = match global {
            Global::OrderedDict if args.is_empty() => Value::Dict(Dict::new(Vec::new(), 1)),
            Global::OrderedDict => {
                return Err(self.refused("OrderedDict called with arguments"));
            }
            Global::RebuildTensorV2 => Value::Tensor(Rc::new(self.rebuild_tensor(&args)?)),
            Global::RebuildParameter | Global::RebuildParameterWithState => match args.first() {
                Some(Value::Tensor(t)) if (3..=4).contains(&args.len()) => Value::Tensor(t.clone()),
                _ => return Err(self.corrupt("_rebuild_parameter needs a tensor")),
            },
            Global::Storage(kind) => {
                return Err(self.refused(format!(
                    "torch.{} is called directly; state dicts name storages by persistent id",
                    kind.class_name()
                )));
            }
        };
        drop(args);
        self.push(value)
    }

    /// `_rebuild_tensor_v2(storage, offset, size, stride, requires_grad,
    /// backward_hooks[, metadata])`.
    fn rebuild_tensor(&self, args: &[Value]) -> Step<TensorRef> {
        let bad = |what: &str| {
            self.corrupt(format!(
                "_rebuild_tensor_v2 needs (storage, offset, size, stride, requires_grad, hooks): {what}"
            ))
        };
        if !(6..=7).contains(&args.len()) {
            return Err(bad(&format!("it got {} arguments", args.len())));
        }
        let Value::Storage(storage) = &args[0] else {
            return Err(bad(&format!("the storage is a {}", args[0].type_name())));
        };
        let Value::Int(offset) = args[1] else {
            return Err(bad(&format!("the offset is a {}", args[1].type_name())));
        };
        let ints = |v: &Value, what: &str| -> Step<Vec<i64>> {
            let Value::Tuple(t) = v else {
                return Err(bad(&format!("the {what} is a {}", v.type_name())));
            };
            t.items()
                .iter()
                .map(|d| match d {
                    Value::Int(n) => Ok(*n),
                    other => Err(bad(&format!("the {what} holds a {}", other.type_name()))),
                })
                .collect()
        };
        Ok(TensorRef {
            storage: storage.clone(),
            offset,
            size: ints(&args[2], "size")?,
            stride: ints(&args[3], "stride")?,
        })
    }

    /// BUILD sets an object's state: an OrderedDict's `_metadata`, a
    /// parameter's attributes. None of it changes the tensors, so it is dropped.
    fn build(&mut self) -> Step {
        let state = self.pop()?;
        match self.top()? {
            Value::Dict(_) | Value::Tensor(_) => {
                state.mark_nested();
                Ok(())
            }
            other => Err(self.corrupt(format!("BUILD on a {}", other.type_name()))),
        }
    }

    /// `("storage", torch.FloatStorage, key, location, numel)`.
    fn persistent_id(&mut self) -> Step {
        let pid = self.pop()?;
        let Value::Tuple(fields) = &pid else {
            return Err(self.corrupt(format!("a persistent id is a {}", pid.type_name())));
        };
        let storage = match fields.items().as_slice() {
            [Value::Str(tag), Value::Global(Global::Storage(kind)), Value::Str(key), Value::Str(_), Value::Int(numel)]
                if &**tag == "storage" =>
            {
                Storage {
                    kind: *kind,
                    key: key.to_string(),
                    numel: *numel,
                }
            }
            _ => return Err(self.corrupt(
                "a persistent id is not (\"storage\", torch.<Type>Storage, key, location, numel)",
            )),
        };
        self.push(Value::Storage(Rc::new(storage)))
    }
}

/// Names of the opcodes this reader refuses on purpose.
fn opcode_name(op: u8) -> Option<&'static str> {
    Some(match op {
        b'i' => "INST",
        b'o' => "OBJ",
        0x81 => "NEWOBJ",
        0x92 => "NEWOBJ_EX",
        b'P' => "PERSID",
        0x82 => "EXT1",
        0x83 => "EXT2",
        0x84 => "EXT4",
        b'I' => "INT",
        b'L' => "LONG",
        0x8b => "LONG4",
        b'F' => "FLOAT",
        b'S' => "STRING",
        b'V' => "UNICODE",
        b'g' => "GET",
        b'p' => "PUT",
        0x8f => "EMPTY_SET",
        0x90 => "ADDITEMS",
        0x91 => "FROZENSET",
        0x96 => "BYTEARRAY8",
        0x97 => "NEXT_BUFFER",
        0x98 => "READONLY_BUFFER",
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Protocol 2 header, then `body`, then STOP.
    fn pickle(body: &[u8]) -> Vec<u8> {
        [&[0x80, 2][..], body, b"."].concat()
    }

    fn refused(body: &[u8]) -> PickleError {
        parse(&pickle(body)).expect_err("must be refused")
    }

    #[test]
    fn memo_reuse_shares_instead_of_copying() {
        // Level 0 is a list of 64 ints; each next level is a list holding the
        // previous one 64 times, through the memo: 64^6 ints if copied.
        let mut body = vec![b']', b'q', 0, b'('];
        body.extend(std::iter::repeat_n([b'K', 7], 64).flatten());
        body.push(b'e');
        for level in 1u8..=6 {
            body.extend([b']', b'q', level, b'(']);
            body.extend(std::iter::repeat_n([b'h', level - 1], 64).flatten());
            body.push(b'e');
        }
        let Value::List(top) = parse(&pickle(&body)).unwrap() else {
            panic!("not a list")
        };
        let items = top.items();
        assert_eq!(items.len(), 64);
        // Every item is the same shared list, not a copy.
        let Value::List(first) = &items[0] else {
            panic!("not a list")
        };
        assert!(items
            .iter()
            .all(|v| matches!(v, Value::List(c) if Rc::ptr_eq(c, first))));
        assert_eq!(top.depth.get(), 7);
    }

    #[test]
    fn nesting_is_bounded_however_it_is_built() {
        // One-tuples wrapping one-tuples: the stack stays at one item.
        let mut body = vec![b')'];
        body.extend(std::iter::repeat_n(0x85, 200_000));
        let e = refused(&body);
        assert_eq!(e.kind, PickleErrorKind::TooLarge, "{e}");
        assert!(e.to_string().contains("nest more than 1000"), "{e}");
        // Many empty lists, each appended to the one below it.
        let mut body = vec![b']'; 5000];
        body.extend(std::iter::repeat_n(b'a', 4999));
        assert_eq!(refused(&body).kind, PickleErrorKind::TooLarge);
        // MAX_DEPTH itself is accepted.
        let mut body = vec![b')'];
        body.extend(std::iter::repeat_n(0x85, MAX_DEPTH - 1));
        assert_eq!(parse(&pickle(&body)).unwrap().depth(), MAX_DEPTH);
    }

    #[test]
    fn a_nested_container_is_frozen() {
        // L = []; M = [L]; L.append(M) would make a cycle through the memo.
        let body = [b']', b'q', 0, b']', b'h', 0, b'a', b'h', 0, b'K', 1, b'a'];
        let e = refused(&body);
        assert!(e.to_string().contains("after nesting"), "{e}");
        // A list appended to itself.
        let e = refused(&[b']', b'q', 0, b'h', 0, b'a']);
        assert!(e.to_string().contains("inside itself"), "{e}");
    }

    #[test]
    fn globals_outside_the_allow_list_are_refused_by_name() {
        let e = refused(b"cposix\nsystem\n");
        assert_eq!(e.kind, PickleErrorKind::Refused);
        assert!(e.to_string().contains("posix.system"), "{e}");
        // The same through STACK_GLOBAL (protocol 4).
        let mut body = Vec::new();
        for s in ["builtins", "eval"] {
            body.push(0x8c);
            body.push(s.len() as u8);
            body.extend(s.as_bytes());
        }
        body.push(0x93);
        assert!(refused(&body).to_string().contains("builtins.eval"));
        // Opcodes that build arbitrary objects are refused by name.
        let e = refused(&[b')', 0x81]);
        assert!(e.to_string().contains("NEWOBJ"), "{e}");
    }

    #[test]
    fn lengths_and_indices_are_checked() {
        let cases: [(&[u8], &str); 7] = [
            (b"X\xff\xff\xff\x7fabc", "runs past the end"),
            (b"\x8d\xff\xff\xff\xff\xff\xff\xff\xff", "runs past the end"),
            (b"r\xff\xff\xff\xff", "stack underflow"),
            (b"j\x05\x00\x00\x00", "memo entry 5"),
            (b"\x8a\x28", "needs 40 more bytes"),
            (b"K\x01(K\x01\x86", "stack underflow"),
            (b"K\x01}s", "stack underflow"),
        ];
        for (body, says) in cases {
            let e = refused(body);
            assert!(e.to_string().contains(says), "{body:?}: {e}");
        }
        assert!(parse(b"\x80\x02").is_err(), "no STOP");
        assert!(parse(&[0x80, 9, b'N', b'.']).is_err(), "protocol 9");
    }

    #[test]
    fn long_integers_sign_extend_and_stop_at_eight_bytes() {
        let int = |body: &[u8]| match parse(&pickle(body)).unwrap() {
            Value::Int(v) => v,
            other => panic!("{other:?}"),
        };
        assert_eq!(int(&[0x8a, 2, 0xff, 0x7f]), 0x7fff);
        assert_eq!(int(&[0x8a, 1, 0xff]), -1);
        assert_eq!(int(&[0x8a, 0]), 0);
        let mut nine = vec![0x8a, 9];
        nine.extend([0; 9]);
        assert_eq!(refused(&nine).kind, PickleErrorKind::Refused);
    }

    #[test]
    fn a_tensor_is_described_not_built() {
        // _rebuild_tensor_v2(("storage", torch.FloatStorage, "0", "cpu", 6), 2,
        //                    (2, 3), (3, 1), False, OrderedDict())
        let mut body = b"ctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storage".to_vec();
        body.extend(b"ctorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x06tQ");
        body.extend(b"K\x02K\x02K\x03\x86K\x03K\x01\x86\x89ccollections\nOrderedDict\n)RtR");
        let Value::Tensor(t) = parse(&pickle(&body)).unwrap() else {
            panic!("not a tensor")
        };
        assert_eq!(t.storage.kind, StorageType::Float);
        assert_eq!((t.storage.key.as_str(), t.storage.numel), ("0", 6));
        assert_eq!(
            (t.offset, &t.size[..], &t.stride[..]),
            (2, &[2, 3][..], &[3, 1][..])
        );
    }
}
