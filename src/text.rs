//! Free text typed by people (material names, operators, notes, abort reasons): what may be
//! stored, and how stored text is shown on a terminal.
//!
//! Control characters in such text are never data: a NUL truncates it in C tools, an ANSI
//! escape sequence (`ESC [ ...`) rewrites the operator's terminal when `goniod status` prints
//! it, and a bidirectional override (U+202E) makes `sample-A` and `A-elpmas` look alike. So
//! names refuse every C0 (U+0000–U+001F) and C1 (U+007F–U+009F) control character and every
//! bidi control; multi-line text (notes, reasons) allows only `\n` and `\t` among them.
//!
//! Older databases may already hold such text, so everything the command line prints from the
//! store goes through [`escape_controls`], which shows each one as a visible escape instead.
//! Pure functions, no I/O: the API and the command line share them.

use std::borrow::Cow;
use std::fmt::Write as _;
use thiserror::Error;

/// Why a piece of text was refused; `field` names where it came from (`material`, `operator`).
#[derive(Clone, Debug, Error, PartialEq, Eq)]
#[error("{field}: {message}")]
pub struct TextError {
    pub field: String,
    pub message: String,
}

/// The bidirectional formatting characters: embeddings and overrides (U+202A–U+202E),
/// isolates (U+2066–U+2069), the left-to-right and right-to-left marks (U+200E, U+200F) and
/// the Arabic letter mark (U+061C).
pub fn is_bidi_control(c: char) -> bool {
    matches!(c, '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}' | '\u{200E}' | '\u{200F}' | '\u{061C}')
}

/// C0 controls, DEL and C1 controls.
pub fn is_control(c: char) -> bool {
    matches!(c, '\u{0}'..='\u{1F}' | '\u{7F}'..='\u{9F}')
}

fn describe(c: char) -> String {
    if is_bidi_control(c) {
        format!("the bidirectional control U+{:04X}", c as u32)
    } else {
        format!("the control character U+{:04X}", c as u32)
    }
}

fn check(field: &str, s: &str, allowed: &[char], what: &str) -> Result<(), TextError> {
    let bad = s
        .chars()
        .enumerate()
        .find(|(_, c)| (is_control(*c) || is_bidi_control(*c)) && !allowed.contains(c));
    match bad {
        None => Ok(()),
        Some((i, c)) => Err(TextError {
            field: field.to_string(),
            message: format!("contains {} at character {}; {what}", describe(c), i + 1),
        }),
    }
}

/// A one-line name (material, operator): no control character at all, no bidi control.
pub fn check_name(field: &str, s: &str) -> Result<(), TextError> {
    check(
        field,
        s,
        &[],
        "names may not hold control characters (tabs and line breaks included) or bidi controls",
    )
}

/// Multi-line free text (notes, reasons): line breaks and tabs, but no other control
/// character and no bidi control.
pub fn check_note(field: &str, s: &str) -> Result<(), TextError> {
    check(
        field,
        s,
        &['\n', '\t'],
        "only line breaks and tabs are allowed among control characters, and no bidi controls",
    )
}

/// `s` with every control character shown as `\xNN` (C0, DEL) or `\u{NN}` (C1) and every
/// bidi control as `\u{NNNN}`, so nothing stored can steer a terminal. Borrowed when clean.
pub fn escape_controls(s: &str) -> Cow<'_, str> {
    if !s.chars().any(|c| is_control(c) || is_bidi_control(c)) {
        return Cow::Borrowed(s);
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        if matches!(c, '\u{0}'..='\u{1F}' | '\u{7F}') {
            let _ = write!(out, "\\x{:02x}", c as u32);
        } else if is_control(c) || is_bidi_control(c) {
            let _ = write!(out, "\\u{{{:x}}}", c as u32);
        } else {
            out.push(c);
        }
    }
    Cow::Owned(out)
}

/// JSON text (as serde_json writes it) with the C1 and bidi controls that serde_json leaves
/// raw written as `\uXXXX` escapes; C0 controls are already escaped by serde_json. The result
/// is the same JSON value, safe to print on a terminal: such characters can only occur inside
/// strings, where a `\u` escape means the same character.
pub fn json_for_terminal(json: &str) -> Cow<'_, str> {
    // Raw C0 characters in serde_json's output are its own line breaks and indentation.
    let unescaped = |c: char| (is_control(c) && c >= '\u{7f}') || is_bidi_control(c);
    if !json.chars().any(unescaped) {
        return Cow::Borrowed(json);
    }
    let mut out = String::with_capacity(json.len() + 8);
    for c in json.chars() {
        if unescaped(c) {
            let _ = write!(out, "\\u{:04x}", c as u32);
        } else {
            out.push(c);
        }
    }
    Cow::Owned(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_refuse_every_control_and_bidi_character() {
        assert!(check_name("material", "frosted glass #2 (Ø 50 mm), café").is_ok());
        for bad in [
            "a\0b",
            "red\u{1b}[31m",
            "tab\there",
            "two\nlines",
            "del\u{7f}",
            "c1\u{85}",
            "c1\u{9b}31m",
            "txt\u{202e}gnp",
            "iso\u{2066}x",
            "mark\u{200f}",
            "alm\u{61c}",
        ] {
            let e = check_name("material", bad).unwrap_err();
            assert_eq!(e.field, "material");
            assert!(e.message.contains("U+"), "{e}");
        }
        let e = check_name("operator", "ab\u{202e}").unwrap_err();
        assert!(
            e.message.contains("U+202E") && e.message.contains("character 3"),
            "{e}"
        );
    }

    #[test]
    fn notes_allow_line_breaks_and_tabs_only() {
        assert!(check_note("reason", "lamp drift\n\tsee log").is_ok());
        assert!(check_note("reason", "cr\r\n").is_err());
        assert!(check_note("reason", "esc\u{1b}[2J").is_err());
        assert!(check_note("reason", "rlo\u{202d}").is_err());
    }

    #[test]
    fn json_for_a_terminal_is_the_same_value() {
        let v = serde_json::json!({"material": "a\u{1b}[31m\u{202e}b\u{85}"});
        let text = serde_json::to_string(&v).unwrap();
        let shown = json_for_terminal(&text);
        assert!(
            !shown.chars().any(|c| is_control(c) || is_bidi_control(c)),
            "{shown}"
        );
        let back: serde_json::Value = serde_json::from_str(&shown).unwrap();
        assert_eq!(back, v);
    }

    #[test]
    fn escaping_leaves_no_control_character() {
        assert!(matches!(escape_controls("plain ü"), Cow::Borrowed(_)));
        assert_eq!(escape_controls("a\u{1b}[31mb"), "a\\x1b[31mb");
        assert_eq!(escape_controls("\0\n\u{7f}"), "\\x00\\x0a\\x7f");
        assert_eq!(escape_controls("x\u{202e}y\u{85}"), "x\\u{202e}y\\u{85}");
        let all: String = (0u32..0x3000).filter_map(char::from_u32).collect();
        let shown = escape_controls(&all);
        assert!(!shown.chars().any(|c| is_control(c) || is_bidi_control(c)));
    }
}
