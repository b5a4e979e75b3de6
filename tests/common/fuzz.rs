//! The inputs of the fuzz campaigns (`tests/fuzz.rs` on the decoders and a station,
//! `tests/fuzz_zenoh.rs` over Zenoh): a valid document with one field made wrong
//! ([`structured`]), mutated bytes ([`mutated`]) and arbitrary bytes ([`arbitrary_or_framed`]).

use proptest::prelude::*;
use serde_json::{json, Value};

/// One field of a valid document made wrong, or not.
#[derive(Debug, Clone)]
pub enum Edit {
    /// The valid document as it is.
    Keep,
    /// A number nudged by a relative amount (an integer by a whole step): mostly still valid.
    Nudge(f64),
    /// The field replaced by a hostile value.
    Set(Value),
    /// The field removed (an array loses that element).
    Remove,
    /// An unknown field added beside it.
    Unknown,
}

pub fn hostile() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        Just(json!("x")),
        Just(json!([])),
        Just(json!({})),
        Just(json!(true)),
        Just(json!(1e308)),
        Just(json!(-1e308)),
        Just(json!(0)),
        Just(json!(-1)),
        Just(json!(1e-300)),
        Just(json!(4294967297u64)),
        Just(json!(u64::MAX)),
        Just(json!(-0.0)),
        Just(json!(900.0)),
        Just(json!(6000.5)),
        Just(json!([1.0])),
        // plausible, but a measured-data alarm in M or Theta (threshold, range, jump)
        Just(json!(45.0)),
        Just(json!(-120.0)),
        Just(json!(20.0)),
    ]
}

pub fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        2 => Just(Edit::Keep),
        3 => (-0.02..0.02f64).prop_map(Edit::Nudge),
        4 => hostile().prop_map(Edit::Set),
        1 => Just(Edit::Remove),
        1 => Just(Edit::Unknown),
    ]
}

/// `path` with every `*` replaced by an index into the array found there (from `pick`).
pub fn resolve(doc: &Value, path: &str, mut pick: usize) -> String {
    let mut at = doc;
    let mut out = String::new();
    for seg in path.split('/').skip(1) {
        let seg = match (seg, at) {
            ("*", Value::Array(a)) if !a.is_empty() => {
                let i = pick % a.len();
                pick /= a.len().max(2);
                i.to_string()
            }
            _ => seg.to_string(),
        };
        at = match at {
            Value::Array(a) => seg.parse::<usize>().ok().and_then(|i| a.get(i)),
            Value::Object(o) => o.get(&seg),
            _ => None,
        }
        .unwrap_or(&Value::Null);
        out.push('/');
        out.push_str(&seg);
    }
    out
}

/// Applies `edit` at `path` of `doc`.
pub fn apply(doc: &mut Value, path: &str, edit: &Edit) {
    let (parent, last) = path.rsplit_once('/').unwrap_or(("", path));
    match edit {
        Edit::Keep => {}
        Edit::Nudge(by) => {
            if let Some(v) = doc.pointer_mut(path) {
                if let Some(n) = v.as_u64() {
                    *v = json!(n + 1);
                } else if let Some(x) = v.as_f64() {
                    *v = json!(x * (1.0 + by) + by * 1e-3);
                }
            }
        }
        Edit::Set(value) => {
            if let Some(v) = doc.pointer_mut(path) {
                *v = value.clone();
            } else if let Some(Value::Object(o)) = doc.pointer_mut(parent) {
                // a field the document leaves out (`aborted`)
                o.insert(last.to_string(), value.clone());
            }
        }
        Edit::Remove => match doc.pointer_mut(parent) {
            Some(Value::Object(o)) => {
                o.remove(last);
            }
            Some(Value::Array(a)) => {
                if let Ok(i) = last.parse::<usize>() {
                    if i < a.len() {
                        a.remove(i);
                    }
                }
            }
            _ => {}
        },
        Edit::Unknown => {
            if let Some(Value::Object(o)) = doc.pointer_mut(parent) {
                o.insert("surplus".into(), json!(1));
            } else if let Value::Object(o) = doc {
                o.insert("surplus".into(), json!(1));
            }
        }
    }
}

/// Structure-aware inputs: `base` with one edit at one of `sites` (JSON pointers, `*` for
/// any element of an array), as JSON; and whether the edit left the document as it was.
pub fn structured(
    base: Value,
    sites: &'static [&'static str],
) -> impl Strategy<Value = (bool, String)> {
    (0..sites.len(), any::<usize>(), edit()).prop_map(move |(site, pick, edit)| {
        let mut doc = base.clone();
        let path = resolve(&doc, sites[site], pick);
        apply(&mut doc, &path, &edit);
        (matches!(edit, Edit::Keep), doc.to_string())
    })
}

/// Mutations of a valid document: byte flips, insertions, deletions, truncation, and
/// replacement of numbers by extreme values; a quarter of the documents are left unedited.
pub fn mutated(base: String) -> impl Strategy<Value = Vec<u8>> {
    let len = base.len();
    let edits = prop_oneof![
        1 => Just(Vec::new()),
        3 => proptest::collection::vec((0..len, 0u8..=255, 0usize..5), 1..8),
    ];
    let extremes = prop_oneof![
        Just("1e308"),
        Just("-1e308"),
        Just("null"),
        Just("NaN"),
        Just("\"x\""),
        Just("[]"),
        Just("{}"),
        Just("-0"),
        Just("99999999999999999999"),
        Just("4294967297"),
    ];
    (edits, proptest::option::of((0..len, extremes))).prop_map(move |(edits, extreme)| {
        let mut b = base.clone().into_bytes();
        if let Some((at, v)) = extreme {
            // replace the number starting at or after `at`
            if let Some(start) = b[at..]
                .iter()
                .position(|c| c.is_ascii_digit() || *c == b'-')
            {
                let start = at + start;
                let end = b[start..]
                    .iter()
                    .position(|c| !(c.is_ascii_digit() || b".-+eE".contains(c)))
                    .map_or(b.len(), |e| start + e);
                b.splice(start..end, v.bytes());
            }
        }
        for (at, byte, kind) in edits {
            let at = at.min(b.len().saturating_sub(1));
            match kind {
                0 if !b.is_empty() => b[at] = byte,
                1 => b.insert(at, byte),
                2 if !b.is_empty() => {
                    b.remove(at);
                }
                3 => b.truncate(at),
                _ => {}
            }
        }
        b
    })
}

/// Mostly arbitrary bytes; one input in four is `valid` framed by JSON white space (which
/// must be accepted).
pub fn arbitrary_or_framed(valid: String) -> impl Strategy<Value = Vec<u8>> {
    let ws = || proptest::collection::vec(prop_oneof![Just(b' '), Just(b'\n'), Just(b'\t')], 0..8);
    prop_oneof![
        3 => proptest::collection::vec(any::<u8>(), 0..4096),
        1 => (ws(), ws()).prop_map(move |(before, after)| {
            [before, valid.clone().into_bytes(), after].concat()
        }),
    ]
}

/// The sites of a `step` problem (the example's fields) that [`structured`] edits.
pub const STEP_SITES: &[&str] = &[
    "/samples",
    "/ts",
    "/law/kind",
    "/law/q_delta/*",
    "/law/q_e/*",
    "/law/uncertainty/scale_model",
    "/limits/alpha/*",
    "/limits/alpha_rate",
    "/limits/y/*",
    "/limits/y_rate",
    "/model/alpha_to_m/gain",
    "/model/alpha_to_m/tau",
    "/model/y_to_theta/gain",
    "/model/y_to_theta/tau",
    "/history/*/alpha/*",
    "/history/*/y/*",
    "/history/*/m/*",
    "/history/*/theta/*",
    "/history/*",
    "/history",
    "/law",
    "/model",
    "/limits",
];
