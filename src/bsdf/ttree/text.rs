//! The nested `{ ... }` text form of a tree: parsing (with line numbers in errors) and writing.

use super::*;
use rayon::prelude::*;

impl TensorTree {
    /// Parses the nested `{ ... }` text form (pruned or not). Values may be separated by
    /// spaces, tabs, newlines or commas. Errors name the line, counted from 1 at the start of
    /// `text`; add an offset with [`TensorTree::parse_at`].
    pub fn parse(text: &str, rank: usize) -> Result<TensorTree, TreeError> {
        Self::parse_at(text, rank, 1)
    }

    /// As [`TensorTree::parse`], with `first_line` the line number of the text's first line.
    pub fn parse_at(text: &str, rank: usize, first_line: usize) -> Result<TensorTree, TreeError> {
        if rank != 3 && rank != 4 {
            return Err(TreeError::Rank(rank));
        }
        let mut t = Tokens {
            s: text.as_bytes(),
            i: 0,
            line: first_line,
        };
        let root = match t.next()? {
            Some(Tok::Open) => parse_node(&mut t, rank, 0)?,
            Some(Tok::Close) => return Err(t.err("'}' without a matching '{'")),
            Some(Tok::Num(_)) => return Err(t.err("a value outside any '{ }'")),
            None => return Err(t.err("empty tensor tree")),
        };
        if let Some(tok) = t.next()? {
            let what = match tok {
                Tok::Open => "another '{'",
                Tok::Close => "an unbalanced '}'",
                Tok::Num(_) => "a value",
            };
            return Err(t.err(&format!("{what} after the end of the tree")));
        }
        Ok(TensorTree { rank, root })
    }

    /// Writes the text form. Values use the shortest representation that reads back to the
    /// same `f32`, so a write/read round trip is exact.
    pub fn write_text(&self, out: &mut String) {
        fn num(out: &mut String, v: f32) {
            write_f32(out, v);
        }
        fn walk(n: &Node, out: &mut String) {
            match n {
                Node::Leaf { values, .. } => {
                    out.push_str("{ ");
                    for &v in values {
                        num(out, v);
                        out.push(' ');
                    }
                    out.push_str("}\n");
                }
                Node::Branch(ch) => {
                    out.push_str("{\n");
                    for c in ch {
                        walk(c, out);
                    }
                    out.push_str("}\n");
                }
            }
        }
        // The root's subtrees are written side by side and joined in order (the same text):
        // a -g 6 tree is ~100,000 numbers.
        match &self.root {
            Node::Branch(ch) if ch.len() > 1 => {
                let parts: Vec<String> = ch
                    .par_iter()
                    .map(|c| {
                        let mut s = String::new();
                        walk(c, &mut s);
                        s
                    })
                    .collect();
                out.push_str("{\n");
                for p in &parts {
                    out.push_str(p);
                }
                out.push_str("}\n");
            }
            root => walk(root, out),
        }
    }

    /// The text form as a new string.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        self.write_text(&mut s);
        s
    }
}

/// Writes the shortest text that reads back to the same `f32`: plain or exponent notation,
/// whichever is shorter (`0.17` rather than `1.7e-1`, `1e-5` rather than `0.00001`).
///
/// Both notations carry the same shortest digits, so the value is formatted once (`{:e}`, into
/// a stack buffer) and the plain form is spelled from its digits and exponent: a tree's text
/// is hundreds of thousands of numbers, and two heap-allocated formats each were most of the
/// time of writing it.
pub fn write_f32(out: &mut String, v: f32) {
    if v == 0.0 {
        out.push('0');
        return;
    }
    if !v.is_finite() {
        out.push_str(&format!("{v}"));
        return;
    }
    let mut buf = StackText::default();
    // A finite f32 in `{:e}` form is at most 15 bytes ("-1.2345678e-45").
    if std::fmt::Write::write_fmt(&mut buf, format_args!("{v:e}")).is_err() {
        out.push_str(&format!("{v:e}"));
        return;
    }
    let exp = buf.as_str();
    let (negative, body) = match exp.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, exp),
    };
    let Some((mantissa, e)) = body.split_once('e') else {
        out.push_str(exp);
        return;
    };
    let Ok(e) = e.parse::<i32>() else {
        out.push_str(exp);
        return;
    };
    let (lead, frac) = mantissa.split_once('.').unwrap_or((mantissa, ""));
    let n = (lead.len() + frac.len()) as i32;
    // Plain notation: the digits with the point moved `e` places, zeros filling the gap.
    let plain_len = negative as i32
        + if e >= 0 {
            n.max(e + 1) + i32::from(n > e + 1)
        } else {
            2 + (-e - 1) + n
        };
    if (exp.len() as i32) < plain_len {
        out.push_str(exp);
        return;
    }
    if negative {
        out.push('-');
    }
    let mut digits = lead.bytes().chain(frac.bytes()).map(char::from);
    if e >= 0 {
        for _ in 0..=e {
            out.push(digits.next().unwrap_or('0'));
        }
        if n > e + 1 {
            out.push('.');
            out.extend(digits);
        }
    } else {
        out.push_str("0.");
        for _ in 0..(-e - 1) {
            out.push('0');
        }
        out.extend(digits);
    }
}

/// A small formatting buffer on the stack (no allocation per number).
#[derive(Default)]
struct StackText {
    bytes: [u8; 32],
    len: usize,
}

impl StackText {
    fn as_str(&self) -> &str {
        std::str::from_utf8(&self.bytes[..self.len]).unwrap_or("")
    }
}

impl std::fmt::Write for StackText {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let end = self.len + s.len();
        if end > self.bytes.len() {
            return Err(std::fmt::Error);
        }
        self.bytes[self.len..end].copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

pub(super) enum Tok {
    Open,
    Close,
    Num(f64),
}

pub(super) struct Tokens<'a> {
    pub(super) s: &'a [u8],
    pub(super) i: usize,
    pub(super) line: usize,
}

impl Tokens<'_> {
    pub(super) fn err(&self, msg: &str) -> TreeError {
        TreeError::Syntax {
            line: self.line,
            msg: msg.to_string(),
        }
    }

    pub(super) fn next(&mut self) -> Result<Option<Tok>, TreeError> {
        while self.i < self.s.len() {
            let c = self.s[self.i];
            match c {
                b'\n' => {
                    self.line += 1;
                    self.i += 1;
                }
                b' ' | b'\t' | b'\r' | b',' => self.i += 1,
                b'{' => {
                    self.i += 1;
                    return Ok(Some(Tok::Open));
                }
                b'}' => {
                    self.i += 1;
                    return Ok(Some(Tok::Close));
                }
                _ => {
                    let start = self.i;
                    while self.i < self.s.len()
                        && !matches!(
                            self.s[self.i],
                            b' ' | b'\t' | b'\r' | b'\n' | b',' | b'{' | b'}'
                        )
                    {
                        self.i += 1;
                    }
                    let word = String::from_utf8_lossy(&self.s[start..self.i]);
                    let v: f64 = word
                        .parse()
                        .map_err(|_| self.err(&format!("'{word}' is not a number")))?;
                    if !v.is_finite() || !(v as f32).is_finite() {
                        return Err(self.err(&format!("value '{word}' is not a finite number")));
                    }
                    if v < 0.0 {
                        return Err(self.err(&format!("negative BSDF value {word}")));
                    }
                    return Ok(Some(Tok::Num(v)));
                }
            }
        }
        Ok(None)
    }
}

/// Parses one node after its opening `{`.
pub(super) fn parse_node(t: &mut Tokens, rank: usize, depth: usize) -> Result<Node, TreeError> {
    if depth >= MAX_DEPTH {
        return Err(t.err("tree nested too deeply"));
    }
    let open_line = t.line;
    match t.next()? {
        None => Err(t.err(&format!(
            "tree ends inside the '{{' opened on line {open_line}"
        ))),
        Some(Tok::Close) => Err(t.err("empty '{ }'")),
        Some(Tok::Open) => {
            let nch = 1usize << rank;
            let mut ch = Vec::with_capacity(nch);
            ch.push(parse_node(t, rank, depth + 1)?);
            while ch.len() < nch {
                match t.next()? {
                    Some(Tok::Open) => ch.push(parse_node(t, rank, depth + 1)?),
                    Some(Tok::Close) => {
                        return Err(t.err(&format!(
                            "branch opened on line {open_line} has {} children, not {nch}",
                            ch.len()
                        )))
                    }
                    Some(Tok::Num(_)) => return Err(t.err("a value among a branch's children")),
                    None => {
                        return Err(t.err(&format!(
                            "tree ends inside the branch opened on line {open_line}"
                        )))
                    }
                }
            }
            match t.next()? {
                Some(Tok::Close) => Ok(Node::Branch(ch)),
                Some(_) => Err(t.err(&format!(
                    "branch opened on line {open_line} has more than {nch} children"
                ))),
                None => Err(t.err(&format!(
                    "tree ends inside the branch opened on line {open_line}"
                ))),
            }
        }
        Some(Tok::Num(v)) => {
            let mut values = vec![v as f32];
            loop {
                match t.next()? {
                    Some(Tok::Num(v)) => values.push(v as f32),
                    Some(Tok::Close) => break,
                    Some(Tok::Open) => return Err(t.err("'{' inside a leaf's values")),
                    None => {
                        return Err(t.err(&format!(
                            "tree ends inside the leaf opened on line {open_line}"
                        )))
                    }
                }
                if values.len() > 1 << MAX_LEAF_LOG2_TOTAL {
                    return Err(t.err("leaf too large"));
                }
            }
            let n = values.len();
            let log2 = (0..=MAX_LEAF_LOG2_TOTAL / rank as u32)
                .find(|&k| 1usize << (k * rank as u32) == n)
                .ok_or_else(|| {
                    t.err(&format!(
                        "leaf opened on line {open_line} holds {n} values; a rank-{rank} leaf holds 2^(k*{rank})"
                    ))
                })?;
            Ok(Node::Leaf {
                log2: log2 as u8,
                values,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::write_f32;

    /// The definition: the shorter of Rust's plain and exponent forms, plain on a tie.
    fn reference(v: f32) -> String {
        if v == 0.0 {
            return "0".into();
        }
        let (plain, exp) = (format!("{v}"), format!("{v:e}"));
        if exp.len() < plain.len() {
            exp
        } else {
            plain
        }
    }

    #[test]
    fn shortest_text_is_the_shorter_of_both_notations() {
        let mut special = vec![
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            0.1,
            0.17,
            1e-5,
            1.5e-7,
            12345.0,
            1e7,
            1.2345678e8,
            f32::MAX,
            f32::MIN_POSITIVE,
            1e-45,
            -3.4e-38,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        for k in -45..=38 {
            special.push(10f32.powi(k));
            special.push(-2.5 * 10f32.powi(k));
        }
        let mut s = 0x9E37_79B9u32;
        let random = (0..300_000).map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            f32::from_bits(s)
        });
        for v in special.into_iter().chain(random) {
            let mut out = String::new();
            write_f32(&mut out, v);
            assert_eq!(out, reference(v), "bits {:#010x}", v.to_bits());
        }
    }
}
