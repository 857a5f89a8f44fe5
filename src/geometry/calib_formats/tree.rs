//! The one tree that YAML and XML calibration files are read into, and the
//! look-ups the readers share: keys, numbers and matrices, each error naming
//! the file and the key.

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4, Vector3};
use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::Marker;

use crate::error::{Error, Result};

/// Deeper nesting than any calibration has is refused while parsing, so
/// that neither the tree nor its drop recurse without bound.
const MAX_DEPTH: usize = 32;

/// More values than any calibration holds (about a million) are refused
/// while parsing, which bounds the tree's memory to some tens of MiB.
const MAX_NODES: u32 = 1 << 20;

/// A file's values: scalars as written, sequences, and maps in file order.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Node {
    Text(String),
    List(Vec<Node>),
    Map(Vec<(String, Node)>),
}

impl Node {
    /// The first YAML document of `text`. OpenCV 3 and 4 start their files
    /// with `%YAML:1.0`, which no YAML parser takes (a directive's name ends
    /// at a space); it is read as `%YAML 1.0`, the directive it stands for.
    pub(super) fn from_yaml(text: &str, path: &Path) -> Result<Node> {
        let text = match text.strip_prefix("%YAML:") {
            Some(rest) => format!("%YAML {rest}"),
            None => text.to_owned(),
        };
        let mut builder = YamlBuilder::default();
        Parser::new_from_str(&text)
            .load(&mut builder, false)
            .map_err(|e| Error::format(path, format!("not YAML: {e}")))?;
        if let Some(message) = builder.refusal {
            return Err(Error::format(path, message));
        }
        builder
            .root
            .ok_or_else(|| Error::format(path, "an empty YAML file"))
    }

    /// An XML file's root element as a map of its child elements, the way
    /// OpenCV's FileStorage writes one (`<opencv_storage>`); the root's name
    /// is returned beside it.
    pub(super) fn from_xml(text: &str, path: &Path) -> Result<(String, Node)> {
        let options = roxmltree::ParsingOptions {
            nodes_limit: MAX_NODES,
            ..Default::default()
        };
        let doc = roxmltree::Document::parse_with_options(text, options)
            .map_err(|e| Error::format(path, format!("not XML: {e}")))?;
        let root = doc.root_element();
        let node = xml_node(root, 0)
            .ok_or_else(|| Error::format(path, "XML nested deeper than any calibration"))?;
        Ok((root.tag_name().name().to_owned(), node))
    }

    fn get(&self, key: &str) -> Option<&Node> {
        match self {
            Node::Map(entries) => entries.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }
}

/// An element with child elements is a map of them (OpenCV writes the items
/// of a sequence of maps as `<_>` elements, which become a list); one
/// without is its text. `None` past [`MAX_DEPTH`].
fn xml_node(element: roxmltree::Node, depth: usize) -> Option<Node> {
    if depth > MAX_DEPTH {
        return None;
    }
    let children: Vec<_> = element.children().filter(|c| c.is_element()).collect();
    if children.is_empty() {
        return Some(Node::Text(element.text().unwrap_or("").to_owned()));
    }
    let items = children
        .iter()
        .map(|c| Some((c.tag_name().name().to_owned(), xml_node(*c, depth + 1)?)))
        .collect::<Option<Vec<_>>>()?;
    if items.iter().all(|(name, _)| name == "_") {
        return Some(Node::List(items.into_iter().map(|(_, n)| n).collect()));
    }
    Some(Node::Map(items))
}

/// Builds the tree from the parser's events; keys are the map's scalars at
/// even positions.
#[derive(Default)]
struct YamlBuilder {
    stack: Vec<Open>,
    nodes: u32,
    root: Option<Node>,
    refusal: Option<String>,
}

enum Open {
    List(Vec<Node>),
    Map(Vec<(String, Node)>, Option<String>),
}

impl YamlBuilder {
    fn push(&mut self, node: Node) {
        self.nodes += 1;
        if self.nodes > MAX_NODES {
            return self.refuse("more values than any calibration holds");
        }
        match self.stack.last_mut() {
            None if self.root.is_none() => self.root = Some(node),
            None => {}
            Some(Open::List(items)) => items.push(node),
            Some(Open::Map(entries, key)) => match (key.take(), node) {
                (Some(k), value) => entries.push((k, value)),
                (None, Node::Text(k)) => *key = Some(k),
                (None, _) => self.refuse("a map key that is not a scalar"),
            },
        }
    }

    fn open(&mut self, open: Open) {
        if self.stack.len() >= MAX_DEPTH {
            self.refuse("YAML nested deeper than any calibration");
        }
        self.stack.push(open);
    }

    fn refuse(&mut self, message: &str) {
        self.refusal.get_or_insert_with(|| message.to_owned());
    }
}

impl MarkedEventReceiver for YamlBuilder {
    fn on_event(&mut self, event: Event, _mark: Marker) {
        if self.refusal.is_some() {
            return;
        }
        match event {
            Event::Scalar(value, ..) => self.push(Node::Text(value)),
            Event::SequenceStart(..) => self.open(Open::List(Vec::new())),
            Event::MappingStart(..) => self.open(Open::Map(Vec::new(), None)),
            Event::SequenceEnd | Event::MappingEnd => match self.stack.pop() {
                Some(Open::List(items)) => self.push(Node::List(items)),
                Some(Open::Map(entries, _)) => self.push(Node::Map(entries)),
                None => {}
            },
            Event::Alias(_) => self.refuse("YAML aliases (*name) are not read in a calibration"),
            _ => {}
        }
    }
}

/// A matrix as the file gives it: its declared shape, where it has one.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Matrix {
    pub shape: Option<Vec<usize>>,
    pub data: Vec<f64>,
}

/// A node of a file, named by its key (`cam1.T_cn_cnm1`) in errors.
#[derive(Clone)]
pub(super) struct Field<'a> {
    node: &'a Node,
    path: &'a Path,
    name: String,
}

impl<'a> Field<'a> {
    pub(super) fn root(node: &'a Node, path: &'a Path) -> Self {
        Field {
            node,
            path,
            name: String::new(),
        }
    }

    pub(super) fn name(&self) -> &str {
        &self.name
    }

    pub(super) fn error(&self, message: impl std::fmt::Display) -> Error {
        Error::format(self.path, format!("key '{}': {message}", self.name))
    }

    pub(super) fn has(&self, key: &str) -> bool {
        self.node.get(key).is_some()
    }

    pub(super) fn get(&self, key: &str) -> Option<Field<'a>> {
        let node = self.node.get(key)?;
        let name = match self.name.as_str() {
            "" => key.to_owned(),
            parent => format!("{parent}.{key}"),
        };
        Some(Field {
            node,
            path: self.path,
            name,
        })
    }

    /// The first of `keys` that the file has; a refusal names them all.
    pub(super) fn first_of(&self, keys: &[&str], what: &str) -> Result<Field<'a>> {
        if let Some(field) = keys.iter().find_map(|k| self.get(k)) {
            return Ok(field);
        }
        let names: Vec<String> = keys.iter().map(|k| format!("'{}'", self.join(k))).collect();
        Err(Error::format(
            self.path,
            format!("missing key {} ({what})", names.join(" or ")),
        ))
    }

    pub(super) fn require(&self, key: &str, what: &str) -> Result<Field<'a>> {
        self.first_of(&[key], what)
    }

    fn join(&self, key: &str) -> String {
        match self.name.as_str() {
            "" => key.to_owned(),
            parent => format!("{parent}.{key}"),
        }
    }

    pub(super) fn text(&self) -> Result<&'a str> {
        match self.node {
            Node::Text(t) => Ok(t.trim()),
            _ => Err(self.error("expected a single value")),
        }
    }

    /// Numbers as a list, or as one text of words (XML, KITTI).
    pub(super) fn numbers(&self) -> Result<Vec<f64>> {
        let mut out = Vec::new();
        let items = match self.node {
            Node::List(items) => items.as_slice(),
            single => std::slice::from_ref(single),
        };
        for item in items {
            let Node::Text(text) = item else {
                return Err(self.error("expected numbers"));
            };
            for word in text.split(|c: char| c.is_whitespace() || c == ',') {
                if !word.is_empty() {
                    out.push(
                        parse_number(word)
                            .ok_or_else(|| self.error(format_args!("'{word}' is not a number")))?,
                    );
                }
            }
        }
        Ok(out)
    }

    /// An `!!opencv-matrix` (`rows cols data`, as ROS writes it too), an
    /// `!!opencv-nd-matrix` (`sizes data`), a list of rows, or a flat list.
    pub(super) fn matrix(&self) -> Result<Matrix> {
        if let Some(data) = self.get("data") {
            let shape = match (self.get("rows"), self.get("cols"), self.get("sizes")) {
                (Some(r), Some(c), _) => vec![self.count(&r)?, self.count(&c)?],
                (_, _, Some(sizes)) => sizes
                    .numbers()?
                    .into_iter()
                    .map(|v| whole(v).ok_or_else(|| sizes.error("expected whole numbers")))
                    .collect::<Result<_>>()?,
                _ => return Err(self.error("a matrix without 'rows' and 'cols' or 'sizes'")),
            };
            let data = data.numbers()?;
            if elements(&shape) != Some(data.len()) {
                return Err(self.error(format_args!(
                    "a {} matrix with {} numbers",
                    shape_text(&shape),
                    data.len()
                )));
            }
            return Ok(Matrix {
                shape: Some(shape),
                data,
            });
        }
        if let Node::List(rows) = self.node {
            if rows.iter().all(|r| matches!(r, Node::List(_))) && !rows.is_empty() {
                return self.rows(rows);
            }
        }
        Ok(Matrix {
            shape: None,
            data: self.numbers()?,
        })
    }

    fn rows(&self, rows: &[Node]) -> Result<Matrix> {
        let mut data = Vec::new();
        for row in rows {
            let field = Field {
                node: row,
                ..self.clone()
            };
            data.push(field.numbers()?);
        }
        let cols = data[0].len();
        if data.iter().any(|r| r.len() != cols) {
            return Err(self.error("rows of different lengths"));
        }
        Ok(Matrix {
            shape: Some(vec![data.len(), cols]),
            data: data.concat(),
        })
    }

    fn count(&self, field: &Field) -> Result<usize> {
        match field.numbers()?[..] {
            [v] => whole(v).ok_or_else(|| field.error("expected a whole number")),
            _ => Err(field.error("expected one whole number")),
        }
    }

    /// A `rows` x `cols` matrix in row-major order.
    pub(super) fn sized(&self, rows: usize, cols: usize) -> Result<Vec<f64>> {
        let m = self.matrix()?;
        let shape_ok = match &m.shape {
            None => true,
            Some(s) => {
                elements(s) == Some(rows * cols)
                    && (s[..] == [rows, cols] || rows == 1 || cols == 1)
            }
        };
        if !shape_ok || m.data.len() != rows * cols {
            let given = m
                .shape
                .as_deref()
                .map_or(format!("{} numbers", m.data.len()), shape_text);
            return Err(self.error(format_args!("expected a {rows}x{cols} matrix, got {given}")));
        }
        Ok(m.data)
    }

    /// A vector: a matrix with at most one side longer than 1.
    pub(super) fn vector(&self) -> Result<Vec<f64>> {
        let m = self.matrix()?;
        if let Some(shape) = &m.shape {
            if shape.iter().filter(|&&s| s > 1).count() > 1 {
                return Err(self.error(format_args!(
                    "expected a vector, got a {} matrix",
                    shape_text(shape)
                )));
            }
        }
        Ok(m.data)
    }

    pub(super) fn matrix3(&self) -> Result<Matrix3<f64>> {
        Ok(Matrix3::from_row_slice(&self.sized(3, 3)?))
    }

    pub(super) fn matrix3x4(&self) -> Result<Matrix3x4<f64>> {
        Ok(Matrix3x4::from_row_slice(&self.sized(3, 4)?))
    }

    pub(super) fn vector3(&self) -> Result<Vector3<f64>> {
        let v = self.vector()?;
        match v[..] {
            [x, y, z] => Ok(Vector3::new(x, y, z)),
            _ => Err(self.error(format_args!("expected 3 numbers, got {}", v.len()))),
        }
    }
}

/// The number of elements of a matrix of `shape`; `None` past `usize`.
fn elements(shape: &[usize]) -> Option<usize> {
    shape
        .iter()
        .try_fold(1usize, |n, &side| n.checked_mul(side))
}

fn shape_text(shape: &[usize]) -> String {
    let sides: Vec<String> = shape.iter().map(usize::to_string).collect();
    sides.join("x")
}

fn whole(v: f64) -> Option<usize> {
    (v.fract() == 0.0 && (0.0..=1e9).contains(&v)).then_some(v as usize)
}

/// A number as C's printf, OpenCV (`.Nan`, `.Inf`, `1.`) or YAML writes it.
pub(super) fn parse_number(word: &str) -> Option<f64> {
    let lower = word.to_ascii_lowercase();
    match lower.as_str() {
        ".nan" => Some(f64::NAN),
        ".inf" | "+.inf" => Some(f64::INFINITY),
        "-.inf" => Some(f64::NEG_INFINITY),
        _ => lower.parse().ok(),
    }
}
