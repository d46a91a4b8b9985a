//! A small, owned XML document tree: just enough to keep every element of a BSDF file (thermal
//! fields, material names, geometry) through a read/write round trip, and to report the line
//! of whatever is wrong.
//!
//! quick-xml does the tokenising; this module turns its events into [`Element`]s with line
//! numbers, resolves character and predefined entity references, and writes the tree back.
//! Comments inside elements are kept; a comment before the XML declaration (seen in the wild)
//! is accepted and written after it, where XML allows it.

use quick_xml::events::{BytesRef, BytesStart, Event};
use quick_xml::Reader;
use std::fmt::Write as _;

/// One element with its attributes and content, and the line its start tag is on.
#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    /// The name as written, possibly with a namespace prefix.
    pub name: String,
    pub attrs: Vec<(String, String)>,
    pub children: Vec<Content>,
    /// 1-based line of the start tag.
    pub line: usize,
}

/// Content of an element.
#[derive(Clone, Debug, PartialEq)]
pub enum Content {
    Element(Element),
    Text(String),
    Comment(String),
}

/// A parsed document: top-level comments and the root element.
#[derive(Clone, Debug, PartialEq)]
pub struct Document {
    /// Comments outside the root element, in order.
    pub comments: Vec<String>,
    pub root: Element,
}

/// A syntax error with the line it was found on.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntaxError {
    pub line: usize,
    pub msg: String,
}

impl Element {
    /// A new element with no attributes or content.
    pub fn new(name: &str) -> Element {
        Element {
            name: name.to_string(),
            attrs: Vec::new(),
            children: Vec::new(),
            line: 0,
        }
    }

    /// The name without a namespace prefix.
    pub fn local_name(&self) -> &str {
        self.name.rsplit(':').next().unwrap_or(&self.name)
    }

    /// Child elements, in order.
    pub fn elements(&self) -> impl Iterator<Item = &Element> {
        self.children.iter().filter_map(|c| match c {
            Content::Element(e) => Some(e),
            _ => None,
        })
    }

    /// The first child element with local name `name`.
    pub fn child(&self, name: &str) -> Option<&Element> {
        self.elements().find(|e| e.local_name() == name)
    }

    /// All child elements with local name `name`.
    pub fn children_named<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Element> + 'a {
        self.elements().filter(move |e| e.local_name() == name)
    }

    /// The concatenated text content (direct text children only).
    pub fn text(&self) -> String {
        let mut s = String::new();
        for c in &self.children {
            if let Content::Text(t) = c {
                s.push_str(t);
            }
        }
        s
    }

    /// The trimmed text of child `name`, if that child exists.
    pub fn child_text(&self, name: &str) -> Option<String> {
        self.child(name).map(|e| e.text().trim().to_string())
    }

    /// An attribute's value by local name.
    pub fn attr(&self, name: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| k.rsplit(':').next() == Some(name))
            .map(|(_, v)| v.as_str())
    }

    /// The element at `path` (child-element indices into `children`, not element ordinals).
    pub fn at_path(&self, path: &[usize]) -> Option<&Element> {
        let mut e = self;
        for &i in path {
            e = match e.children.get(i)? {
                Content::Element(c) => c,
                _ => return None,
            };
        }
        Some(e)
    }

    /// Appends a child element and returns its index in `children`.
    pub fn push(&mut self, e: Element) -> usize {
        self.children.push(Content::Element(e));
        self.children.len() - 1
    }

    /// Appends a child holding only text.
    pub fn push_text_child(&mut self, name: &str, text: &str) -> usize {
        let mut e = Element::new(name);
        e.children.push(Content::Text(text.to_string()));
        self.push(e)
    }
}

/// Counts lines up to a byte offset, incrementally.
struct Lines<'a> {
    s: &'a [u8],
    pos: usize,
    line: usize,
}

impl Lines<'_> {
    fn at(&mut self, offset: usize) -> usize {
        let end = offset.min(self.s.len());
        if end > self.pos {
            self.line += self.s[self.pos..end]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
            self.pos = end;
        }
        self.line
    }
}

/// Deepest element nesting accepted (BSDF files use about 8); deeper input is refused rather
/// than risking the stack in recursive walks and drops.
const MAX_DEPTH: usize = 256;

/// Parses a whole document. Total: every malformed input is an error with a line number.
/// One loop over quick-xml's events with one arm per event kind, kept whole so the element
/// stack, the depth limit and the line bookkeeping live in one place.
pub fn parse(text: &str) -> Result<Document, SyntaxError> {
    let mut reader = Reader::from_str(text);
    reader.config_mut().check_end_names = true;
    let mut lines = Lines {
        s: text.as_bytes(),
        pos: 0,
        line: 1,
    };
    let mut stack: Vec<Element> = Vec::new();
    let mut root: Option<Element> = None;
    let mut comments = Vec::new();
    let err = |line: usize, msg: String| SyntaxError { line, msg };
    loop {
        let before = reader.buffer_position() as usize;
        let ev = match reader.read_event() {
            Ok(ev) => ev,
            Err(e) => {
                let line = lines.at(reader.error_position() as usize);
                return Err(err(line, format!("malformed XML: {e}")));
            }
        };
        let line = lines.at(before);
        match ev {
            Event::Start(_) | Event::Empty(_) => {
                let (s, self_closing) = match &ev {
                    Event::Start(s) => (s, false),
                    Event::Empty(s) => (s, true),
                    _ => unreachable!(),
                };
                let el = element_at(s, line)?;
                if stack.len() >= MAX_DEPTH {
                    return Err(err(
                        line,
                        format!("elements nested deeper than {MAX_DEPTH}"),
                    ));
                }
                if root.is_some() && stack.is_empty() {
                    return Err(err(line, format!("second root element <{}>", el.name)));
                }
                // An empty-element tag closes at once.
                if self_closing {
                    close(el, &mut stack, &mut root);
                } else {
                    stack.push(el);
                }
            }
            Event::End(e) => {
                let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                let Some(el) = stack.pop() else {
                    return Err(err(line, format!("</{name}> without a start tag")));
                };
                if el.name != name {
                    return Err(err(
                        line,
                        format!("</{name}> closes <{}> opened on line {}", el.name, el.line),
                    ));
                }
                close(el, &mut stack, &mut root);
            }
            Event::Text(t) => {
                let s = t
                    .decode()
                    .map_err(|e| err(line, format!("bad text encoding: {e}")))?;
                push_text(&mut stack, &s, line)?;
            }
            Event::CData(c) => {
                let s = String::from_utf8_lossy(&c).into_owned();
                push_text(&mut stack, &s, line)?;
            }
            Event::GeneralRef(r) => {
                let resolved = resolve_reference(&r, line)?;
                push_text(&mut stack, &resolved, line)?;
            }
            Event::Comment(c) => {
                let s = String::from_utf8_lossy(&c).into_owned();
                match stack.last_mut() {
                    Some(top) => top.children.push(Content::Comment(s)),
                    None => comments.push(s),
                }
            }
            Event::Decl(_) | Event::PI(_) | Event::DocType(_) => {}
            Event::Eof => break,
        }
    }
    if let Some(open) = stack.last() {
        let line = lines.at(text.len());
        return Err(err(
            line,
            format!(
                "truncated XML: <{}> opened on line {} is not closed",
                open.name, open.line
            ),
        ));
    }
    let root = root.ok_or_else(|| err(lines.at(text.len()), "no root element".to_string()))?;
    Ok(Document { comments, root })
}

/// A start or empty-element tag as an element without children: its name and unescaped
/// attributes.
fn element_at(s: &BytesStart<'_>, line: usize) -> Result<Element, SyntaxError> {
    let err = |msg: String| SyntaxError { line, msg };
    let name = String::from_utf8_lossy(s.name().as_ref()).into_owned();
    let mut attrs = Vec::new();
    for a in s.attributes() {
        let a = a.map_err(|e| err(format!("bad attribute in <{name}>: {e}")))?;
        let key = String::from_utf8_lossy(a.key.as_ref()).into_owned();
        let val = a
            .unescape_value()
            .map_err(|e| err(format!("bad attribute {key} in <{name}>: {e}")))?
            .into_owned();
        attrs.push((key, val));
    }
    Ok(Element {
        name,
        attrs,
        children: Vec::new(),
        line,
    })
}

/// The text of a character reference or one of XML's predefined entities; any other entity
/// is an error (BSDF files declare none).
fn resolve_reference(r: &BytesRef<'_>, line: usize) -> Result<String, SyntaxError> {
    let err = |msg: String| SyntaxError { line, msg };
    if r.is_char_ref() {
        match r.resolve_char_ref() {
            Ok(Some(c)) => Ok(c.to_string()),
            _ => Err(err("invalid character reference".to_string())),
        }
    } else {
        let name = String::from_utf8_lossy(r).into_owned();
        match quick_xml::escape::resolve_predefined_entity(&name) {
            Some(s) => Ok(s.to_string()),
            None => Err(err(format!("unknown entity &{name};"))),
        }
    }
}

fn close(el: Element, stack: &mut [Element], root: &mut Option<Element>) {
    match stack.last_mut() {
        Some(parent) => parent.children.push(Content::Element(el)),
        None => *root = Some(el),
    }
}

fn push_text(stack: &mut [Element], s: &str, line: usize) -> Result<(), SyntaxError> {
    match stack.last_mut() {
        Some(top) => {
            // Merge with a preceding text node (entity references split text).
            if let Some(Content::Text(t)) = top.children.last_mut() {
                t.push_str(s);
            } else {
                top.children.push(Content::Text(s.to_string()));
            }
            Ok(())
        }
        None if s.trim().is_empty() => Ok(()),
        None => Err(SyntaxError {
            line,
            msg: "text outside the root element".to_string(),
        }),
    }
}

/// Escapes text for element content.
pub fn escape_text(s: &str, out: &mut String) {
    // Runs without a special character are copied whole: a tree's text is megabytes of
    // digits, pushed one `char` at a time it was half the time of writing the document.
    let mut start = 0;
    for (i, b) in s.bytes().enumerate() {
        let entity = match b {
            b'&' => "&amp;",
            b'<' => "&lt;",
            b'>' => "&gt;",
            _ => continue,
        };
        // `i` is at an ASCII byte, so both slices end on character boundaries.
        out.push_str(&s[start..i]);
        out.push_str(entity);
        start = i + 1;
    }
    out.push_str(&s[start..]);
}

fn escape_attr(s: &str, out: &mut String) {
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '"' => out.push_str("&quot;"),
            '\n' => out.push_str("&#10;"),
            _ => out.push(c),
        }
    }
}

/// Writes a document. `replace(path)` may supply the whole content of the element at `path`
/// (used for `ScatteringData`, whose text is regenerated from the data).
pub fn write(doc: &Document, replace: &dyn Fn(&[usize]) -> Option<String>, out: &mut String) {
    out.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    for c in &doc.comments {
        let _ = writeln!(out, "<!--{}-->", c.replace("--", "- -"));
    }
    let mut path = Vec::new();
    write_element(&doc.root, &mut path, replace, out);
    out.push('\n');
}

fn write_element(
    e: &Element,
    path: &mut Vec<usize>,
    replace: &dyn Fn(&[usize]) -> Option<String>,
    out: &mut String,
) {
    out.push('<');
    out.push_str(&e.name);
    for (k, v) in &e.attrs {
        out.push(' ');
        out.push_str(k);
        out.push_str("=\"");
        escape_attr(v, out);
        out.push('"');
    }
    out.push('>');
    if let Some(content) = replace(path) {
        escape_text(&content, out);
    } else {
        for (i, c) in e.children.iter().enumerate() {
            match c {
                Content::Text(t) => escape_text(t, out),
                Content::Comment(t) => {
                    let _ = write!(out, "<!--{}-->", t.replace("--", "- -"));
                }
                Content::Element(ch) => {
                    path.push(i);
                    write_element(ch, path, replace, out);
                    path.pop();
                }
            }
        }
    }
    out.push_str("</");
    out.push_str(&e.name);
    out.push('>');
}

/// A canonical form for comparing documents: local element names, attributes sorted, text
/// trimmed, whitespace-only text and comments dropped, and the content of elements for which
/// `skip` is true left out. One line per element or text.
pub fn canonical(e: &Element, skip: &dyn Fn(&Element) -> bool) -> String {
    fn walk(e: &Element, depth: usize, skip: &dyn Fn(&Element) -> bool, out: &mut String) {
        let mut attrs: Vec<(&str, &str)> = e
            .attrs
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        attrs.sort();
        let _ = write!(out, "{}<{}", " ".repeat(depth), e.local_name());
        for (k, v) in attrs {
            let _ = write!(out, " {k}={v:?}");
        }
        out.push_str(">\n");
        if skip(e) {
            return;
        }
        for c in &e.children {
            match c {
                Content::Element(ch) => walk(ch, depth + 1, skip, out),
                Content::Text(t) if !t.trim().is_empty() => {
                    let _ = writeln!(out, "{}{:?}", " ".repeat(depth + 1), t.trim());
                }
                _ => {}
            }
        }
    }
    let mut out = String::new();
    walk(e, 0, skip, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_escapes_markup_and_keeps_everything_else() {
        for (text, want) in [
            ("", ""),
            ("plain 0.17 1e-5\n", "plain 0.17 1e-5\n"),
            ("a<b&c>d", "a&lt;b&amp;c&gt;d"),
            ("&&", "&amp;&amp;"),
            ("über <Glas> ±1 °", "über &lt;Glas&gt; ±1 °"),
            ("<", "&lt;"),
        ] {
            let mut out = String::from("x");
            escape_text(text, &mut out);
            assert_eq!(out, format!("x{want}"), "{text:?}");
        }
    }

    #[test]
    fn parses_with_lines_entities_and_comments() {
        let text = "<!-- before the declaration -->\n<?xml version=\"1.0\"?>\n<a x=\"1 &amp; 2\">\n <b>t &lt; u&#33;</b>\n <!-- inside -->\n <c/>\n</a>\n";
        let d = parse(text).unwrap();
        assert_eq!(d.comments, vec![" before the declaration ".to_string()]);
        assert_eq!(d.root.attr("x"), Some("1 & 2"));
        let b = d.root.child("b").unwrap();
        assert_eq!(b.text(), "t < u!");
        assert_eq!(b.line, 4);
        assert!(d.root.child("c").unwrap().children.is_empty());
        let mut s = String::new();
        write(&d, &|_| None, &mut s);
        let again = parse(&s).unwrap();
        let skip = |_: &Element| false;
        assert_eq!(canonical(&again.root, &skip), canonical(&d.root, &skip));
    }

    #[test]
    fn malformed_documents_are_errors() {
        for (text, want) in [
            ("<a><b></a>", "</a>"),
            ("<a><b>", "not closed"),
            ("<a></a><b></b>", "second root"),
            ("", "no root"),
            ("<a>&bogus;</a>", "unknown entity"),
            ("<a x=1></a>", "attribute"),
            ("junk<a></a>", "outside"),
            (&"<a>".repeat(10_000), "nested deeper"),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.msg.contains(want), "{text:?}: {}", e.msg);
        }
        let e = parse("<a>\n<b>\n</c>\n</a>").unwrap_err();
        assert_eq!(e.line, 3, "{}", e.msg);
    }
}
