//! The layering of ARCHITECTURE.md, checked: reads every file under `src/` and fails, naming
//! each `file:line`, when
//!
//! - the numerical core (`src/model`, `src/law`, `src/solver`, `src/limits.rs`,
//!   `src/signal.rs`, `src/reference.rs`) reaches a station, host, service, dashboard or
//!   storage module, or uses `zenoh`, `axum`, `tokio` or `rusqlite`;
//! - the station logic (`src/station`) uses `zenoh` or `axum`, or a concrete store
//!   (`SqliteStore`, `rusqlite`, `crate::storage::sqlite`);
//! - the storage (`src/storage`) reaches the station logic, the host, an adapter, the
//!   composition root or the accounts' rules (it writes what it is given);
//! - the operator's meters (`src/telemetry.rs`) reach any other layer, or the metrics
//!   exporter (`src/exporter.rs`) the adapters, the composition root or the storage;
//! - the service (`src/service`) reaches the dashboard, or the dashboard the service.
//!
//! What counts as a use: a `crate::` path (in a `use` or in code, `use crate::{a, b::c}`
//! groups included), a `self::`/`super::` path resolved from the file's module (inline
//! modules inside a file are not tracked), a path rooted at an external crate (`zenoh::`,
//! `use tokio;`, `::axum::`, `extern crate`), and for named types, the bare identifier.
//! Comments (`//`, `/* */`, doc comments) and string and character literals are ignored.

use std::path::{Path, PathBuf};

/// What the files of one layer must not use.
struct Rule {
    /// The layer, for the report.
    layer: &'static str,
    /// Its files: paths relative to the crate root; a path ending in `/` covers a folder.
    scope: &'static [&'static str],
    /// Modules of this crate it must not reach (`a` or `a::b`, by path prefix).
    modules: &'static [&'static str],
    /// External crates it must not use.
    crates: &'static [&'static str],
    /// Identifiers it must not name at all.
    names: &'static [&'static str],
}

const RULES: &[Rule] = &[
    Rule {
        layer: "numerical core",
        scope: &[
            "src/model/",
            "src/law/",
            "src/solver/",
            "src/limits.rs",
            "src/signal.rs",
            "src/reference.rs",
        ],
        modules: &["station", "host", "service", "dashboard", "storage"],
        crates: &["zenoh", "axum", "tokio", "rusqlite"],
        names: &[],
    },
    Rule {
        // the ROS 2 encodings: pure, what the adapter in src/service/ros2.rs puts on the wire
        layer: "ROS 2 encodings",
        scope: &["src/ros2/"],
        modules: &["station", "host", "service", "dashboard", "storage", "app"],
        crates: &["zenoh", "axum", "tokio", "rusqlite"],
        names: &[],
    },
    Rule {
        layer: "station logic",
        scope: &["src/station/"],
        modules: &["storage::sqlite", "host", "service", "dashboard", "app"],
        crates: &["zenoh", "axum", "rusqlite"],
        names: &["SqliteStore"],
    },
    Rule {
        layer: "station host",
        scope: &["src/host/"],
        modules: &["storage::sqlite", "service", "dashboard", "app"],
        crates: &["zenoh", "axum", "rusqlite"],
        names: &["SqliteStore"],
    },
    Rule {
        // the store writes what it is given: it knows no station rule, no adapter
        layer: "storage",
        scope: &["src/storage/"],
        modules: &["station", "host", "service", "dashboard", "app", "accounts"],
        crates: &["zenoh", "axum"],
        names: &[],
    },
    Rule {
        // the operator's meters: told names and numbers, they know no station or adapter
        layer: "telemetry",
        scope: &["src/telemetry.rs"],
        modules: &[
            "station",
            "host",
            "service",
            "dashboard",
            "storage",
            "app",
            "exporter",
        ],
        crates: &["zenoh", "axum", "tokio", "rusqlite"],
        names: &[],
    },
    Rule {
        // GET /metrics: a thin adapter over the host, like the dashboard
        layer: "metrics exporter",
        scope: &["src/exporter.rs"],
        modules: &["service", "dashboard", "app", "storage"],
        crates: &["zenoh", "rusqlite"],
        names: &["SqliteStore"],
    },
    Rule {
        layer: "service",
        scope: &["src/service/"],
        modules: &["dashboard", "app"],
        crates: &[],
        names: &[],
    },
    Rule {
        layer: "dashboard",
        scope: &["src/dashboard/"],
        modules: &["service", "app"],
        crates: &[],
        names: &[],
    },
    Rule {
        // the concrete store is chosen in the composition root (`src/app/`) only
        layer: "everything but storage and the composition root",
        scope: &[
            "src/service/",
            "src/dashboard/",
            "src/accounts/",
            "src/cli/",
            "src/main.rs",
            "src/robot.rs",
            "src/problem.rs",
            "src/protocol/",
            "src/study/",
            "src/plant/",
        ],
        modules: &["storage::sqlite"],
        crates: &["rusqlite"],
        names: &["SqliteStore"],
    },
];

impl Rule {
    fn covers(&self, file: &str) -> bool {
        self.scope.iter().any(|s| {
            if s.ends_with('/') {
                file.starts_with(s)
            } else {
                file == *s
            }
        })
    }
}

/// `source` with comments and the insides of string and character literals blanked out
/// (line breaks kept, so offsets keep their line numbers).
fn code_only(source: &str) -> Vec<char> {
    let c: Vec<char> = source.chars().collect();
    let mut out = c.clone();
    let blank = |out: &mut Vec<char>, from: usize, to: usize| {
        for ch in &mut out[from..to.min(c.len())] {
            if *ch != '\n' {
                *ch = ' ';
            }
        }
    };
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            let end = (i..c.len()).find(|&j| c[j] == '\n').unwrap_or(c.len());
            blank(&mut out, i, end);
            i = end;
        } else if c[i] == '/' && next == Some('*') {
            // block comments nest in Rust
            let (mut depth, mut j) = (1, i + 2);
            while j < c.len() && depth > 0 {
                if c[j] == '/' && c.get(j + 1) == Some(&'*') {
                    depth += 1;
                    j += 2;
                } else if c[j] == '*' && c.get(j + 1) == Some(&'/') {
                    depth -= 1;
                    j += 2;
                } else {
                    j += 1;
                }
            }
            blank(&mut out, i, j);
            i = j;
        } else if c[i] == 'r'
            && (next == Some('"') || next == Some('#'))
            && (i == 0 || !is_ident(c[i - 1]))
        {
            // raw string r"..." or r#"..."#
            let hashes = (i + 1..c.len()).take_while(|&j| c[j] == '#').count();
            let open = i + 1 + hashes;
            if c.get(open) != Some(&'"') {
                i += 1;
                continue;
            }
            let mut j = open + 1;
            while j < c.len() {
                if c[j] == '"' && (1..=hashes).all(|h| c.get(j + h) == Some(&'#')) {
                    break;
                }
                j += 1;
            }
            blank(&mut out, open + 1, j);
            i = j + 1 + hashes;
        } else if c[i] == '"' {
            let mut j = i + 1;
            while j < c.len() && c[j] != '"' {
                j += if c[j] == '\\' { 2 } else { 1 };
            }
            blank(&mut out, i + 1, j);
            i = j + 1;
        } else if c[i] == '\'' {
            // a character literal ('x', '\n', '\u{1F600}'), not a lifetime ('a)
            let end = if next == Some('\\') {
                (i + 2..c.len().min(i + 12)).find(|&j| c[j] == '\'')
            } else if c.get(i + 2) == Some(&'\'') {
                Some(i + 2)
            } else {
                None
            };
            match end {
                Some(e) => {
                    blank(&mut out, i + 1, e);
                    i = e + 1;
                }
                None => i += 1,
            }
        } else {
            i += 1;
        }
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

fn skip_space(c: &[char], mut i: usize) -> usize {
    while i < c.len() && c[i].is_whitespace() {
        i += 1;
    }
    i
}

fn ident_at(c: &[char], i: usize) -> Option<(String, usize)> {
    let end = (i..c.len()).find(|&j| !is_ident(c[j])).unwrap_or(c.len());
    (end > i).then(|| (c[i..end].iter().collect(), end))
}

/// Whether `::` follows position `i` (after white space); the position after it.
fn colons(c: &[char], i: usize) -> Option<usize> {
    let i = skip_space(c, i);
    (c.get(i) == Some(&':') && c.get(i + 1) == Some(&':')).then_some(i + 2)
}

/// The paths of a use tree or path starting at `i` (after a `crate::`-like root), each with
/// the offset where it starts; `prefix` is the path so far.
fn paths(c: &[char], i: usize, prefix: Vec<String>, out: &mut Vec<(Vec<String>, usize)>) {
    let i = skip_space(c, i);
    if c.get(i) == Some(&'{') {
        // a group: comma-separated subtrees up to the matching brace
        let mut j = i + 1;
        loop {
            j = skip_space(c, j);
            match c.get(j) {
                None | Some('}') => return,
                Some(',') => j += 1,
                _ => {
                    let start = j;
                    paths(c, start, prefix.clone(), out);
                    // skip this subtree
                    let mut depth = 0;
                    while j < c.len() {
                        match c[j] {
                            '{' => depth += 1,
                            '}' if depth == 0 => break,
                            '}' => depth -= 1,
                            ',' if depth == 0 => break,
                            _ => {}
                        }
                        j += 1;
                    }
                }
            }
        }
    }
    let mut path = prefix;
    let mut j = i;
    while let Some((seg, end)) = ident_at(c, j) {
        path.push(seg);
        match colons(c, end) {
            Some(k) if c.get(skip_space(c, k)) == Some(&'{') => {
                return paths(c, k, path, out);
            }
            Some(k) => j = skip_space(c, k),
            None => break,
        }
    }
    if c.get(j) == Some(&'*') {
        path.push("*".into());
    }
    out.push((path, i));
}

/// The module path of a file under `src/` (`src/station/config.rs` -> `station::config`).
fn module_of(file: &str) -> Vec<String> {
    let rel = file.trim_start_matches("src/").trim_end_matches(".rs");
    let mut m: Vec<String> = rel.split('/').map(String::from).collect();
    if matches!(m.last().map(String::as_str), Some("mod" | "lib" | "main")) {
        m.pop();
    }
    m
}

/// Every path of this crate (resolved from the crate root) and every external-crate root
/// the file uses, each with its line; and every identifier with its line.
#[derive(Default)]
struct Uses {
    internal: Vec<(Vec<String>, usize)>,
    external: Vec<(String, usize)>,
    idents: Vec<(String, usize)>,
}

/// Records the paths starting at `from` under `base` (a module path from the crate root).
fn rooted(c: &[char], lines: &[usize], base: Vec<String>, from: usize, u: &mut Uses) {
    let mut found = Vec::new();
    paths(c, from, base, &mut found);
    for (path, at) in found {
        u.internal.push((path, lines[at.min(lines.len() - 1)]));
    }
}

fn uses(file: &str, source: &str) -> Uses {
    let c = code_only(source);
    // the line of every offset
    let mut lines = Vec::with_capacity(c.len() + 1);
    let mut line = 1;
    for &ch in &c {
        lines.push(line);
        if ch == '\n' {
            line += 1;
        }
    }
    lines.push(line);
    let module = module_of(file);
    let mut u = Uses::default();
    // the identifiers so far, to tell `use x;` and `extern crate x;`
    let mut before: Vec<String> = Vec::new();
    let mut i = 0;
    while i < c.len() {
        if !is_ident(c[i]) || c[i].is_ascii_digit() || (i > 0 && is_ident(c[i - 1])) {
            i += 1;
            continue;
        }
        let Some((word, end)) = ident_at(&c, i) else {
            i += 1;
            continue;
        };
        u.idents.push((word.clone(), lines[i]));
        // a path root, not a later segment of a path (`a::word`); `::word` is absolute
        let mut head = i;
        while head > 0 && c[head - 1].is_whitespace() {
            head -= 1;
        }
        let after_colons = head >= 2 && c[head - 1] == ':' && c[head - 2] == ':';
        let absolute = after_colons && {
            let mut k = head - 2;
            while k > 0 && c[k - 1].is_whitespace() {
                k -= 1;
            }
            k == 0 || !is_ident(c[k - 1])
        };
        if !after_colons || absolute {
            let n = before.len();
            let prev = before.last().map(String::as_str);
            match (word.as_str(), colons(&c, end)) {
                ("crate", Some(k)) => rooted(&c, &lines, Vec::new(), k, &mut u),
                ("self", Some(k)) => rooted(&c, &lines, module.clone(), k, &mut u),
                ("super", Some(mut k)) => {
                    let mut base = module.clone();
                    base.pop();
                    // super::super::...
                    while let Some((w, e)) = ident_at(&c, skip_space(&c, k)) {
                        match (w.as_str(), colons(&c, e)) {
                            ("super", Some(next)) => {
                                base.pop();
                                k = next;
                            }
                            _ => break,
                        }
                    }
                    rooted(&c, &lines, base, k, &mut u);
                }
                (_, Some(_)) => u.external.push((word.clone(), lines[i])),
                (_, None) if prev == Some("use") => u.external.push((word.clone(), lines[i])),
                (_, None) if n >= 2 && before[n - 2] == "extern" && before[n - 1] == "crate" => {
                    u.external.push((word.clone(), lines[i]))
                }
                _ => {}
            }
        }
        before.push(word);
        i = end;
    }
    u
}

/// The violations of `rule` in `file` (relative to the crate root), as `file:line: ...`.
fn violations(rule: &Rule, file: &str, source: &str) -> Vec<String> {
    let u = uses(file, source);
    let mut found: Vec<(usize, String)> = Vec::new();
    for (path, line) in &u.internal {
        for m in rule.modules {
            let forbidden: Vec<&str> = m.split("::").collect();
            if path.len() >= forbidden.len() && path.iter().zip(&forbidden).all(|(a, b)| a == b) {
                found.push((*line, format!("uses crate::{}", path.join("::"))));
            }
        }
    }
    for (name, line) in &u.external {
        if rule.crates.contains(&name.as_str()) {
            found.push((*line, format!("uses the crate {name}")));
        }
    }
    for (name, line) in &u.idents {
        if rule.names.contains(&name.as_str()) {
            found.push((*line, format!("names {name}")));
        }
    }
    found.sort();
    found.dedup();
    found
        .into_iter()
        .map(|(line, what)| format!("{file}:{line}: {} {what}", rule.layer))
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn the_layers_use_only_what_they_may() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    files.sort();
    assert!(files.len() > 20, "src/ read: {} files", files.len());
    let mut report = Vec::new();
    let mut checked = 0;
    for path in &files {
        let rel = path
            .strip_prefix(root)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let source = std::fs::read_to_string(path).unwrap();
        for rule in RULES.iter().filter(|r| r.covers(&rel)) {
            checked += 1;
            report.extend(violations(rule, &rel, &source));
        }
    }
    // every rule covers files that exist
    for rule in RULES {
        assert!(
            files.iter().any(|p| rule.covers(
                &p.strip_prefix(root)
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/")
            )),
            "{}: no file in {:?}",
            rule.layer,
            rule.scope
        );
    }
    println!(
        "architecture: {checked} file checks, {} violations",
        report.len()
    );
    assert!(
        report.is_empty(),
        "layering violated:\n{}",
        report.join("\n")
    );
}

// The checker itself: it must find what it is there to find, and nothing else.

fn check(file: &str, source: &str) -> Vec<String> {
    RULES
        .iter()
        .filter(|r| r.covers(file))
        .flat_map(|r| violations(r, file, source))
        .collect()
}

#[test]
fn the_checker_reports_each_kind_of_violation_with_its_line() {
    let core = "\
use std::fmt;
use crate::station::Station;
use crate::{limits::InputLimits, storage::Store};
use crate::{
    signal::interleave,
    dashboard::{Dashboard, DashboardSettings},
};
fn f() { let _ = crate::service::DATABASE; }
use tokio::sync::watch;
fn g() -> zenoh::Result<()> { ::axum::serve(); Ok(()) }
use rusqlite;
extern crate rusqlite;
";
    assert_eq!(
        check("src/law/mod.rs", core),
        [
            "src/law/mod.rs:2: numerical core uses crate::station::Station",
            "src/law/mod.rs:3: numerical core uses crate::storage::Store",
            "src/law/mod.rs:6: numerical core uses crate::dashboard::Dashboard",
            "src/law/mod.rs:6: numerical core uses crate::dashboard::DashboardSettings",
            "src/law/mod.rs:8: numerical core uses crate::service::DATABASE",
            "src/law/mod.rs:9: numerical core uses the crate tokio",
            "src/law/mod.rs:10: numerical core uses the crate axum",
            "src/law/mod.rs:10: numerical core uses the crate zenoh",
            "src/law/mod.rs:11: numerical core uses the crate rusqlite",
            "src/law/mod.rs:12: numerical core uses the crate rusqlite",
        ]
    );
    // relative paths are resolved from the file's module
    let station = "\
use super::super::storage::sqlite::Open;
use super::validate::check;
fn open(s: &mut SqliteStore) {}
use axum::Router;
";
    assert_eq!(
        check("src/station/control.rs", station),
        [
            "src/station/control.rs:1: station logic uses crate::storage::sqlite::Open",
            "src/station/control.rs:3: station logic names SqliteStore",
            "src/station/control.rs:4: station logic uses the crate axum",
        ]
    );
    assert_eq!(
        check("src/service/mod.rs", "use crate::dashboard::Dashboard;\n"),
        ["src/service/mod.rs:1: service uses crate::dashboard::Dashboard"]
    );
    assert_eq!(
        check(
            "src/dashboard/api.rs",
            "\n\nuse crate::service::{View, StationHandle};\n"
        ),
        [
            "src/dashboard/api.rs:3: dashboard uses crate::service::StationHandle",
            "src/dashboard/api.rs:3: dashboard uses crate::service::View",
        ]
    );
}

#[test]
fn the_checker_ignores_comments_strings_and_what_is_allowed() {
    let clean = r##"
//! Reached through [`crate::storage::Store`]; never zenoh::open.
/// use crate::service::Service;
/* use tokio::spawn; /* nested */ use axum::Router; */
use crate::limits::InputLimits;
use super::lifted::LiftedSystem;
fn f(config: &Config) -> String {
    let _ = config.zenoh.listen;
    let _ = ZenohSettings::default();
    let c = '"'; let l: &'static str = "crate::station::Station";
    let r = r#"tokio::spawn "quoted" crate::service"#;
    format!("zenoh::{}", "x")
}
"##;
    assert_eq!(check("src/model/mod.rs", clean), Vec::<String>::new());
    // the station may use the storage interface, and the service the station
    let allowed = "use crate::storage::{AuditEntry, Store};\nuse tokio::sync::watch;\n";
    assert_eq!(
        check("src/station/station.rs", allowed),
        Vec::<String>::new()
    );
    assert_eq!(
        check("src/service/mod.rs", "use crate::host::StationHost;\n"),
        Vec::<String>::new()
    );
    // the composition root alone (with storage) picks the concrete store
    assert_eq!(
        check(
            "src/app/mod.rs",
            "use crate::storage::{SharedStore, SqliteStore};\n"
        ),
        Vec::<String>::new()
    );
    assert_eq!(
        check("src/service/mod.rs", "use crate::storage::SqliteStore;\n").len(),
        1,
        "an adapter naming the concrete store"
    );
    // files outside every rule are not checked
    assert_eq!(
        check(
            "src/cli/serve.rs",
            "use crate::dashboard::Dashboard; use crate::service::Service;"
        ),
        Vec::<String>::new()
    );
}
