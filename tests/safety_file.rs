//! The safety file (issue #31, point 6): `docs/safety/hazards.md` traces every hazard to
//! tests that exist, and `docs/safety/sbom.cdx.json` lists exactly the crates `Cargo.lock`
//! builds into the service. Self-checks feed the checkers bad input, so they can fail.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::Path;

use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn read(path: &str) -> String {
    let full = Path::new(ROOT).join(path);
    std::fs::read_to_string(&full).unwrap_or_else(|e| panic!("{}: {e}", full.display()))
}

/// Written past the test harness's capture, so that it shows in every run.
fn notice(text: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{text}");
}

// ---------------------------------------------------------------------------------------
// hazards.md

/// A test named in the hazard file: `tests/<file>.rs::<function>`.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct TestRef {
    /// `<file>` of `tests/<file>.rs`.
    file: String,
    function: String,
}

impl std::fmt::Display for TestRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "tests/{}.rs::{}", self.file, self.function)
    }
}

/// What the checker found in a hazard file.
#[derive(Debug, Default)]
struct HazardReport {
    /// The hazards' ids in file order.
    hazards: Vec<String>,
    /// Every test the file names (anywhere in it), each once.
    named: BTreeSet<TestRef>,
    /// Hazards whose tests are `pending`.
    pending: Vec<String>,
    /// What is wrong: tests that do not exist, hazards without a `Tests` line, malformed
    /// references; empty when the file is sound.
    errors: Vec<String>,
}

fn is_ident(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with(|c: char| c.is_ascii_digit())
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// The spans between backticks on `line`.
fn code_spans(line: &str) -> Vec<&str> {
    line.split('`').skip(1).step_by(2).collect()
}

/// A code span that names a test: `Some(Ok(ref))`; one that looks like a test reference but is
/// malformed: `Some(Err(why))`; anything else (a file, a function, the form itself with its
/// `<placeholders>`): `None`.
fn test_ref(span: &str) -> Option<Result<TestRef, String>> {
    let rest = span.strip_prefix("tests/").filter(|r| !r.contains('<'))?;
    let (file, function) = rest.split_once("::")?;
    let Some(file) = file.strip_suffix(".rs").filter(|f| is_ident(f)) else {
        return Some(Err(format!("`{span}`: the file must be tests/<file>.rs")));
    };
    if !is_ident(function) {
        return Some(Err(format!("`{span}`: {function:?} is no function name")));
    }
    Some(Ok(TestRef {
        file: file.into(),
        function: function.into(),
    }))
}

/// The tests of a `- Tests:` line's value: `Ok(None)` for `pending`, `Ok(Some(refs))` for a
/// comma-separated list of references, each in backticks, else why not.
fn tests_line(value: &str) -> Result<Option<Vec<TestRef>>, String> {
    let value = value.trim();
    if value == "pending" {
        return Ok(None);
    }
    if value.is_empty() {
        return Err("names no test (write `pending` if they are being written)".into());
    }
    value
        .split(',')
        .map(|item| {
            let item = item.trim();
            let span = item
                .strip_prefix('`')
                .and_then(|i| i.strip_suffix('`'))
                .filter(|s| !s.contains('`'))
                .ok_or_else(|| format!("{item:?} is not `tests/<file>.rs::<function>`"))?;
            match test_ref(span) {
                Some(r) => r,
                None => Err(format!("`{span}` is not tests/<file>.rs::<function>")),
            }
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

/// Checks a hazard file's `text` against the test files in `tests_dir`: every hazard
/// (`### H<n>: ...`, numbered from 1 in order) has exactly one `- Tests:` line, either
/// `pending` or references `tests/<file>.rs::<function>`; the summary table has a row per
/// hazard; and every reference anywhere in the file names a file of `tests_dir` that holds
/// `fn <function>(`. A file that names no test at all is an error too.
fn check_hazards(text: &str, tests_dir: &Path) -> HazardReport {
    let mut report = HazardReport::default();
    // (id, heading line, Tests lines seen)
    let mut sections: Vec<(String, usize, usize)> = Vec::new();
    let mut in_hazard = false;
    for (i, line) in text.lines().enumerate() {
        let at = i + 1;
        for span in code_spans(line) {
            match test_ref(span) {
                Some(Ok(r)) => {
                    report.named.insert(r);
                }
                Some(Err(e)) => report.errors.push(format!("line {at}: {e}")),
                None => {}
            }
        }
        if let Some(heading) = line.strip_prefix("### ") {
            let id = heading.split(':').next().unwrap_or("").trim();
            let n = sections.len() + 1;
            if id != format!("H{n}") || !heading.contains(':') {
                report.errors.push(format!(
                    "line {at}: hazard heading {line:?} should be `### H{n}: <title>`"
                ));
            }
            sections.push((id.to_string(), at, 0));
            in_hazard = true;
            continue;
        }
        if line.starts_with("## ") || line.starts_with("# ") {
            in_hazard = false;
            continue;
        }
        let Some(value) = line.strip_prefix("- Tests:") else {
            continue;
        };
        let Some(section) = sections.last_mut().filter(|_| in_hazard) else {
            report
                .errors
                .push(format!("line {at}: a `- Tests:` line outside a hazard"));
            continue;
        };
        section.2 += 1;
        match tests_line(value) {
            Ok(None) => report.pending.push(section.0.clone()),
            Ok(Some(_)) => {}
            Err(e) => report
                .errors
                .push(format!("line {at}: {}: Tests: {e}", section.0)),
        }
    }
    for (id, at, lines) in &sections {
        if *lines != 1 {
            report.errors.push(format!(
                "{id} (line {at}) has {lines} `- Tests:` lines, expected one"
            ));
        }
        let row = format!("| {id} ");
        if !text.lines().any(|l| l.starts_with(&row)) {
            report
                .errors
                .push(format!("{id} has no row in the risk-control summary"));
        }
    }
    if sections.is_empty() {
        report
            .errors
            .push("no hazard (`### H1: ...`) in the file".into());
    }
    if report.named.is_empty() {
        report.errors.push("the file names no test at all".into());
    }
    let mut files: BTreeMap<&str, Option<String>> = BTreeMap::new();
    for r in &report.named {
        let source = files.entry(&r.file).or_insert_with(|| {
            std::fs::read_to_string(tests_dir.join(format!("{}.rs", r.file))).ok()
        });
        match source {
            None => report
                .errors
                .push(format!("{r}: no file tests/{}.rs", r.file)),
            Some(s) if !s.contains(&format!("fn {}(", r.function)) => report.errors.push(format!(
                "{r}: tests/{}.rs has no `fn {}(`",
                r.file, r.function
            )),
            Some(_) => {}
        }
    }
    report.hazards = sections.into_iter().map(|(id, _, _)| id).collect();
    report
}

/// Every test `docs/safety/hazards.md` names exists: its file is in `tests/` and holds
/// `fn <name>(`; every hazard has one `Tests` line and a row in the summary; the file names
/// tests at all. Hazards whose tests are `pending` pass and are reported on stderr.
#[test]
fn every_test_the_hazard_file_names_exists() {
    let text = read("docs/safety/hazards.md");
    let report = check_hazards(&text, &Path::new(ROOT).join("tests"));
    assert!(
        report.errors.is_empty(),
        "docs/safety/hazards.md:\n  {}",
        report.errors.join("\n  ")
    );
    notice(&format!(
        "docs/safety/hazards.md: {} hazards, {} tests named, all present",
        report.hazards.len(),
        report.named.len()
    ));
    for id in &report.pending {
        notice(&format!("docs/safety/hazards.md: {id}: tests pending"));
    }
}

/// The hazard checker can fail: it reports a test that does not exist, a file that does not
/// exist, a malformed reference, a hazard without a `Tests` line or with two, a hazard
/// missing from the summary and a file that names no test; it accepts `pending` and reports
/// it.
#[test]
fn the_hazard_checker_reports_what_is_missing() {
    let tests = Path::new(ROOT).join("tests");
    let good = "### H1: a\n\
                - Tests: `tests/safety_file.rs::every_test_the_hazard_file_names_exists`\n\
                ### H2: b\n\
                - Tests: pending\n\
                ## Summary\n\
                | H1 a | x |\n\
                | H2 b | x |\n";
    let r = check_hazards(good, &tests);
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    assert_eq!((r.hazards.len(), r.named.len()), (2, 1));
    assert_eq!(r.pending, ["H2"]);

    let bad = "### H1: a\n\
               - Tests: `tests/safety.rs::no_such_test`, `tests/no_such_file.rs::a_test`\n\
               ### H2: b\n\
               - Tests: tests/safety.rs::unquoted\n\
               ### H3: c\n\
               ### H5: d\n\
               - Tests: pending\n\
               - Tests: pending\n\
               ## Summary\n\
               | H1 a | x |\n\
               Mentioned in passing: `tests/safety.rs::also_missing`, `tests/Bad-File.rs::x`.\n";
    let r = check_hazards(bad, &tests);
    let all = r.errors.join("\n");
    for expected in [
        "tests/safety.rs::no_such_test: tests/safety.rs has no `fn no_such_test(`",
        "tests/no_such_file.rs::a_test: no file tests/no_such_file.rs",
        "tests/safety.rs::also_missing: tests/safety.rs has no `fn also_missing(`",
        "`tests/Bad-File.rs::x`: the file must be tests/<file>.rs",
        "H2: Tests: \"tests/safety.rs::unquoted\" is not `tests/<file>.rs::<function>`",
        "H3 (line 5) has 0 `- Tests:` lines, expected one",
        "should be `### H4: <title>`",
        "H5 (line 6) has 2 `- Tests:` lines, expected one",
        "H2 has no row in the risk-control summary",
    ] {
        assert!(all.contains(expected), "missing {expected:?} in:\n{all}");
    }
    assert_eq!(r.pending, ["H5", "H5"]);

    let none = "### H1: a\n- Tests: pending\n| H1 a |\n";
    let r = check_hazards(none, &tests);
    assert_eq!(r.errors, ["the file names no test at all"]);
    assert!(!check_hazards("", &tests).errors.is_empty());
}

// ---------------------------------------------------------------------------------------
// the SBOM

/// The packages of a `Cargo.lock`: `(name, version)` -> its `dependencies` entries
/// (`name`, `name version` or `name version (source)`).
fn lock_packages(lock: &str) -> Result<BTreeMap<(String, String), Vec<String>>, String> {
    fn quoted(v: &str) -> Option<String> {
        let v = v.trim().trim_end_matches(',');
        v.strip_prefix('"')?.strip_suffix('"').map(str::to_string)
    }
    let mut packages = BTreeMap::new();
    // name, version, dependencies of the [[package]] being read
    let mut current: Option<(Option<String>, Option<String>, Vec<String>)> = None;
    let mut in_deps = false;
    let mut finish = |c: Option<(Option<String>, Option<String>, Vec<String>)>| match c {
        Some((Some(n), Some(v), d)) => {
            packages.insert((n, v), d);
            Ok(())
        }
        Some((n, v, _)) => Err(format!(
            "a [[package]] without name or version: {n:?} {v:?}"
        )),
        None => Ok(()),
    };
    for line in lock.lines() {
        let t = line.trim();
        if in_deps {
            if t.starts_with(']') {
                in_deps = false;
            } else if let (Some(c), Some(d)) = (current.as_mut(), quoted(t)) {
                c.2.push(d);
            }
            continue;
        }
        if t == "[[package]]" {
            finish(current.take())?;
            current = Some((None, None, Vec::new()));
        } else if t.starts_with('[') {
            finish(current.take())?;
        } else if let (Some(c), Some((key, value))) = (current.as_mut(), t.split_once('=')) {
            match key.trim() {
                "name" => c.0 = quoted(value),
                "version" => c.1 = quoted(value),
                "dependencies" => {
                    let v = value.trim();
                    if let Some(inline) = v.strip_prefix('[').and_then(|v| v.strip_suffix(']')) {
                        c.2.extend(inline.split(',').filter_map(quoted));
                    } else {
                        in_deps = v == "[";
                    }
                }
                _ => {}
            }
        }
    }
    finish(current.take())?;
    Ok(packages)
}

/// The `[package]` name of a `Cargo.toml` and the packages (not the renamed keys) of its
/// normal and build dependencies: `[dependencies]`, `[build-dependencies]` and their
/// `[target.'...'.]` forms. Dev-dependencies are not built into the service.
fn manifest_dependencies(manifest: &str) -> (String, BTreeSet<String>) {
    let mut section = String::new();
    let (mut name, mut deps) = (String::new(), BTreeSet::new());
    for line in manifest.lines() {
        let t = line.split('#').next().unwrap_or("").trim();
        if t.starts_with('[') {
            section = t.trim_matches(|c| c == '[' || c == ']').to_string();
            continue;
        }
        let Some((key, value)) = t.split_once('=') else {
            continue;
        };
        let key = key.trim().trim_matches('"');
        let normal = section == "dependencies"
            || section == "build-dependencies"
            || (section.starts_with("target.")
                && (section.ends_with(".dependencies")
                    || section.ends_with(".build-dependencies")));
        if section == "package" && key == "name" {
            name = value.trim().trim_matches('"').to_string();
        } else if normal {
            // `alias = { package = "real", ... }`
            let package = value
                .split_once("package")
                .and_then(|(_, rest)| rest.trim_start().strip_prefix('='))
                .and_then(|rest| rest.trim_start().strip_prefix('"'))
                .and_then(|rest| rest.split('"').next());
            deps.insert(package.unwrap_or(key).to_string());
        }
    }
    (name, deps)
}

/// The crates `cargo-cyclonedx --target all` lists for the manifest's package: the closure
/// of its normal and build dependencies over `Cargo.lock`'s `dependencies` lists (every
/// platform's), without the package itself; and the locked version of each direct one.
#[allow(clippy::type_complexity)]
fn expected_components(
    lock: &str,
    manifest: &str,
) -> Result<(BTreeSet<(String, String)>, BTreeSet<(String, String)>), String> {
    let packages = lock_packages(lock)?;
    let mut versions: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (n, v) in packages.keys() {
        versions.entry(n).or_default().push(v);
    }
    let resolve = |entry: &str| -> Result<(String, String), String> {
        let mut parts = entry.split_whitespace();
        let name = parts.next().unwrap_or("");
        match (parts.next(), versions.get(name).map(Vec::as_slice)) {
            (Some(v), _) => Ok((name.into(), v.into())),
            (None, Some([v])) => Ok((name.into(), (*v).into())),
            (None, found) => Err(format!(
                "Cargo.lock: dependency {entry:?} is ambiguous or unknown ({found:?})"
            )),
        }
    };
    let (root_name, direct) = manifest_dependencies(manifest);
    let roots: Vec<_> = packages
        .iter()
        .filter(|((n, _), _)| *n == root_name)
        .collect();
    let [(_, root_deps)] = roots.as_slice() else {
        return Err(format!(
            "Cargo.lock holds {} packages named {root_name:?}, expected one",
            roots.len()
        ));
    };
    let mut start = BTreeSet::new();
    for entry in root_deps.iter() {
        let dep = resolve(entry)?;
        if direct.contains(&dep.0) {
            start.insert(dep);
        }
    }
    let found: BTreeSet<&String> = start.iter().map(|(n, _)| n).collect();
    if let Some(missing) = direct.iter().find(|d| !found.contains(d)) {
        return Err(format!(
            "Cargo.lock: {root_name} has no dependency {missing:?}"
        ));
    }
    let (mut seen, mut todo) = (BTreeSet::new(), start.iter().cloned().collect::<Vec<_>>());
    while let Some(p) = todo.pop() {
        if !seen.insert(p.clone()) {
            continue;
        }
        let deps = packages
            .get(&p)
            .ok_or_else(|| format!("Cargo.lock: no package {}@{}", p.0, p.1))?;
        for entry in deps {
            todo.push(resolve(entry)?);
        }
    }
    seen.retain(|(n, _)| *n != root_name);
    Ok((seen, start))
}

/// The components of a CycloneDX BOM (nested ones too) as `(name, version)`.
fn sbom_components(sbom: &Value) -> Result<BTreeSet<(String, String)>, String> {
    fn walk(list: &Value, out: &mut BTreeSet<(String, String)>) -> Result<(), String> {
        for c in list.as_array().map(Vec::as_slice).unwrap_or_default() {
            let field = |k: &str| {
                c[k].as_str()
                    .map(str::to_string)
                    .ok_or_else(|| format!("a component without {k}: {c}"))
            };
            out.insert((field("name")?, field("version")?));
            walk(&c["components"], out)?;
        }
        Ok(())
    }
    if sbom["bomFormat"] != "CycloneDX" {
        return Err(format!(
            "bomFormat is {}, not \"CycloneDX\"",
            sbom["bomFormat"]
        ));
    }
    let mut out = BTreeSet::new();
    walk(&sbom["components"], &mut out)?;
    Ok(out)
}

/// Where the SBOM differs from what `lock` and `manifest` say it lists; empty when it is
/// current. The number of components on success.
fn sbom_differences(lock: &str, manifest: &str, sbom: &Value) -> Result<usize, Vec<String>> {
    let (expected, direct) = expected_components(lock, manifest).map_err(|e| vec![e])?;
    let listed = sbom_components(sbom).map_err(|e| vec![e])?;
    let locked = lock_packages(lock).map_err(|e| vec![e])?;
    let at = |(n, v): &(String, String)| format!("{n}@{v}");
    let mut errors = Vec::new();
    let (root, _) = manifest_dependencies(manifest);
    let described = &sbom["metadata"]["component"]["name"];
    if described != root.as_str() {
        errors.push(format!(
            "the SBOM describes {described}, not the package {root}"
        ));
    }
    for p in &direct {
        if !listed.contains(p) {
            errors.push(format!("direct dependency {} is not in the SBOM", at(p)));
        }
    }
    for p in &listed {
        if !locked.contains_key(p) {
            errors.push(format!("{} is in the SBOM but not in Cargo.lock", at(p)));
        } else if !expected.contains(p) {
            errors.push(format!(
                "{} is in the SBOM but not a normal or build dependency of {root}",
                at(p)
            ));
        }
    }
    for p in &expected {
        if !listed.contains(p) {
            errors.push(format!("{} (Cargo.lock) is not in the SBOM", at(p)));
        }
    }
    if errors.is_empty() {
        Ok(listed.len())
    } else {
        Err(errors)
    }
}

/// `docs/safety/sbom.cdx.json` is current: its components (name@version) are exactly the
/// crates of `Cargo.lock` that `rehab-ilc` is built from (the closure of its normal and build
/// dependencies, every platform's: what `cargo cyclonedx --target all` lists), every direct
/// dependency with its locked version, and it describes `rehab-ilc`. Regenerate it with
/// `deploy/sbom.sh`.
#[test]
fn the_sbom_lists_exactly_the_crates_cargo_lock_builds_into_the_service() {
    let sbom: Value = serde_json::from_str(&read("docs/safety/sbom.cdx.json"))
        .expect("docs/safety/sbom.cdx.json is JSON");
    match sbom_differences(&read("Cargo.lock"), &read("Cargo.toml"), &sbom) {
        Ok(n) => notice(&format!(
            "docs/safety/sbom.cdx.json: {n} components, as Cargo.lock"
        )),
        Err(e) => panic!(
            "docs/safety/sbom.cdx.json is not current (run deploy/sbom.sh):\n  {}",
            e.join("\n  ")
        ),
    }
}

/// The SBOM checker can fail: on a small lock file it finds the closure of the normal
/// dependencies only (not a dev-dependency, not the package itself), and names a crate
/// missing from the SBOM, one at another version, one only a dev-dependency needs, one not in
/// `Cargo.lock`, and a BOM that describes another package.
#[test]
fn the_sbom_checker_names_each_difference() {
    let manifest = "[package]\nname = \"app\"\nversion = \"0.1.0\"\n\n\
                    [dependencies]\nleft = \"1\"\nalias = { package = \"right\", version = \"2\" }\n\n\
                    [dev-dependencies]\ntester = \"1\" # only the tests\n";
    let lock = "version = 4\n\n\
                [[package]]\nname = \"app\"\nversion = \"0.1.0\"\ndependencies = [\n \"left\",\n \"right\",\n \"tester\",\n]\n\n\
                [[package]]\nname = \"left\"\nversion = \"1.0.0\"\nsource = \"registry+https://github.com/rust-lang/crates.io-index\"\n\
                dependencies = [\n \"shared 0.1.0\",\n]\n\n\
                [[package]]\nname = \"right\"\nversion = \"2.1.0\"\ndependencies = [\"shared 0.2.0\"]\n\n\
                [[package]]\nname = \"shared\"\nversion = \"0.1.0\"\n\n\
                [[package]]\nname = \"shared\"\nversion = \"0.2.0\"\n\n\
                [[package]]\nname = \"tester\"\nversion = \"1.0.0\"\ndependencies = [\n \"helper\",\n]\n\n\
                [[package]]\nname = \"helper\"\nversion = \"1.0.0\"\n";
    let (expected, direct) = expected_components(lock, manifest).unwrap();
    let pair = |n: &str, v: &str| (n.to_string(), v.to_string());
    assert_eq!(
        expected,
        BTreeSet::from([
            pair("left", "1.0.0"),
            pair("right", "2.1.0"),
            pair("shared", "0.1.0"),
            pair("shared", "0.2.0"),
        ])
    );
    assert_eq!(
        direct,
        BTreeSet::from([pair("left", "1.0.0"), pair("right", "2.1.0")])
    );
    let bom = |name: &str, components: &[(&str, &str)]| {
        serde_json::json!({
            "bomFormat": "CycloneDX",
            "metadata": {"component": {"name": name, "version": "0.1.0"}},
            "components": components
                .iter()
                .map(|(n, v)| serde_json::json!({"name": n, "version": v}))
                .collect::<Vec<_>>(),
        })
    };
    let current = bom(
        "app",
        &[
            ("left", "1.0.0"),
            ("right", "2.1.0"),
            ("shared", "0.1.0"),
            ("shared", "0.2.0"),
        ],
    );
    assert_eq!(sbom_differences(lock, manifest, &current), Ok(4));

    let stale = bom(
        "other",
        &[
            ("left", "1.0.0"),
            ("right", "2.0.0"),
            ("shared", "0.1.0"),
            ("helper", "1.0.0"),
            ("ghost", "9.9.9"),
        ],
    );
    let errors = sbom_differences(lock, manifest, &stale).unwrap_err();
    assert_eq!(
        errors,
        [
            "the SBOM describes \"other\", not the package app",
            "direct dependency right@2.1.0 is not in the SBOM",
            "ghost@9.9.9 is in the SBOM but not in Cargo.lock",
            "helper@1.0.0 is in the SBOM but not a normal or build dependency of app",
            "right@2.0.0 is in the SBOM but not in Cargo.lock",
            "right@2.1.0 (Cargo.lock) is not in the SBOM",
            "shared@0.2.0 (Cargo.lock) is not in the SBOM",
        ]
    );
    let not_a_bom = serde_json::json!({"components": []});
    assert!(sbom_differences(lock, manifest, &not_a_bom).is_err());
}
