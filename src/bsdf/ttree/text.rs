//! The nested `{ ... }` text form of a tree: parsing (with line numbers in errors) and writing.

use super::*;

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
        walk(&self.root, out);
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
pub fn write_f32(out: &mut String, v: f32) {
    if v == 0.0 {
        out.push('0');
        return;
    }
    let plain = format!("{v}");
    let exp = format!("{v:e}");
    out.push_str(if exp.len() < plain.len() {
        &exp
    } else {
        &plain
    });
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
