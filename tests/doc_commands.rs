//! Examples that cannot rot (issue #28, point 2): every command the README and the guides
//! show is run here, in the order a reader meets them, and its output checked where the
//! document shows one.
//!
//! The documents show commands only in ```` ```console ```` blocks, one per `$ ` line; the
//! lines after a command, up to the next, are what it prints: each must appear, in order, as
//! a line of its output (`[..]` matches any text within a line, `...` any lines). A block of
//! `sh`, `bash` or `shell` is refused: it would not be run.
//!
//! How each program is run:
//! - `rehab-ilc ARGS` and `cargo run [--release] -- ARGS`: the binary this suite built, in a
//!   sandbox (a fresh working directory holding copies of `deploy/`, `examples/`, `proto/`,
//!   `docs/` and `ros2/`; `/etc/rehab-ilc/` and `/var/backups/rehab-ilc/` inside the sandbox,
//!   the former holding the configuration `sandbox_config` writes: the example's ports
//!   without the clinic's TLS files; any other absolute path is refused). The documents name
//!   the default ports (7447 for Zenoh, 8080 for the dashboard, 9464 for metrics), so the
//!   test needs them free and says so when they are not. `serve` runs in the background from the moment it says it serves
//!   until the document's next `serve`, a `restore` (which wants the service stopped) or the
//!   document's end, and must not stop before; every other command must exit 0 (a password
//!   it asks for comes on standard input).
//! - `python3 examples/...` and `curl`: run the same way, against the `serve` running.
//! - `cargo test` and `cargo bench`: not run again here (this suite is what they run; the
//!   ignored campaigns are on demand), but each must name a test or bench target that exists
//!   and a filter that matches one of its functions.
//! - `cargo install`: not run (CI installs what it needs itself); the versions must be those
//!   the project pins (`zenohd` that of `Cargo.lock`, `cargo-cyclonedx` that of
//!   `deploy/sbom.sh`).
//!
//! Anything else fails the test: the documents may show only commands this file can run or
//! check.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The documents whose commands are run.
fn documents() -> Vec<PathBuf> {
    let root = repo();
    let mut docs = vec![root.join("README.md"), root.join("proto/README.md")];
    let mut stack = vec![root.join("docs")];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "md") {
                docs.push(path);
            }
        }
    }
    docs.sort();
    docs
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A command a document shows, with the output it shows.
#[derive(Debug, Clone)]
struct Shown {
    /// `file:line`.
    at: String,
    command: String,
    output: Vec<String>,
}

/// The commands of `text` (the document `name`); errors for blocks that are not run.
fn commands(name: &str, text: &str) -> Result<Vec<Shown>, String> {
    let mut shown: Vec<Shown> = Vec::new();
    let mut fence: Option<String> = None;
    for (i, line) in text.lines().enumerate() {
        let at = format!("{name}:{}", i + 1);
        let trimmed = line.trim_start();
        if let Some(rest) = trimmed.strip_prefix("```") {
            match fence {
                None => {
                    let info = rest.trim().to_string();
                    if ["sh", "bash", "shell", "zsh"].contains(&info.as_str()) {
                        return Err(format!(
                            "{at}: a ```{info} block: show commands in ```console blocks (`$ ` \
                             lines), which tests/doc_commands.rs runs"
                        ));
                    }
                    fence = Some(info);
                }
                Some(_) => fence = None,
            }
            continue;
        }
        if fence.as_deref() != Some("console") {
            continue;
        }
        if let Some(command) = trimmed.strip_prefix("$ ") {
            shown.push(Shown {
                at,
                command: command.trim().to_string(),
                output: Vec::new(),
            });
        } else if let Some(last) = shown.last_mut() {
            last.output.push(line.to_string());
        } else if !trimmed.is_empty() {
            return Err(format!("{at}: output before any `$ ` command"));
        }
    }
    Ok(shown)
}

/// Words of a command line, as a shell splits them (single and double quotes).
fn words(command: &str) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    let mut word = String::new();
    let mut quote: Option<char> = None;
    let mut any = false;
    for c in command.chars() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => word.push(c),
            None if c == '\'' || c == '"' => {
                quote = Some(c);
                any = true;
            }
            None if c.is_whitespace() => {
                if any || !word.is_empty() {
                    out.push(std::mem::take(&mut word));
                }
                any = false;
            }
            None if "|&;<>$`\\*?".contains(c) => {
                return Err(format!(
                    "{c:?}: no pipes, redirections, variables or globs (run as one program)"
                ))
            }
            None => word.push(c),
        }
    }
    if quote.is_some() {
        return Err("an unclosed quote".into());
    }
    if any || !word.is_empty() {
        out.push(word);
    }
    Ok(out)
}

/// Whether `actual` shows every line of `expected`, in order (`[..]` any text within a
/// line, `...` any lines between).
fn shows(expected: &[String], actual: &str) -> Result<(), String> {
    let lines: Vec<&str> = actual.lines().collect();
    let mut next = 0;
    for want in expected.iter().map(|l| l.trim_end()) {
        if want.trim() == "..." || want.trim().is_empty() {
            continue;
        }
        let found = (next..lines.len()).find(|&i| line_matches(want, lines[i]));
        match found {
            Some(i) => next = i + 1,
            None => {
                return Err(format!(
                    "the output has no line {want:?} (after line {next}):\n{actual}"
                ))
            }
        }
    }
    Ok(())
}

fn line_matches(pattern: &str, line: &str) -> bool {
    let pieces: Vec<&str> = pattern.split("[..]").collect();
    if pieces.len() == 1 {
        return line.trim_end() == pattern;
    }
    let mut rest = line.trim_end();
    for (k, piece) in pieces.iter().enumerate() {
        if k == 0 {
            let Some(r) = rest.strip_prefix(piece) else {
                return false;
            };
            rest = r;
        } else if k == pieces.len() - 1 {
            return rest.ends_with(piece);
        } else {
            let Some(at) = rest.find(piece) else {
                return false;
            };
            rest = &rest[at + piece.len()..];
        }
    }
    true
}

/// Where a document's commands run.
struct Sandbox {
    _dir: tempfile::TempDir,
    root: PathBuf,
    work: PathBuf,
    path: String,
    /// The `serve` running, with its output.
    serving: Option<(Child, Arc<Mutex<String>>, String)>,
}

/// The password a command asking for one reads from standard input.
const PASSWORD: &str = "docs-example-password-1";

/// `/etc/rehab-ilc/rehab-ilc.toml` of the sandbox: the example configuration's addresses
/// (Zenoh on 7447, the dashboard on 8080, metrics on 9464) and its three stations, the
/// database in the sandbox, without the clinic's TLS files.
fn sandbox_config(root: &Path) -> String {
    format!(
        "data_dir = {:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\n[metrics]\nlisten = \
         \"127.0.0.1:9464\"\n[dashboard]\nlisten = \"127.0.0.1:8080\"\n{}",
        root.join("var/lib/rehab-ilc"),
        (1..=3)
            .map(|i| format!("[[station]]\nid = \"station-{i}\"\npatient = \"P-00{i}\"\n"))
            .collect::<String>()
    )
}

impl Sandbox {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let work = root.join("work");
        for d in [
            "work",
            "bin",
            "etc/rehab-ilc",
            "var/backups/rehab-ilc",
            "var/lib",
        ] {
            std::fs::create_dir_all(root.join(d)).unwrap();
        }
        // copies: a command's output never lands in the repository
        for d in ["deploy", "examples", "proto", "docs", "ros2"] {
            copy_dir(&repo().join(d), &work.join(d));
        }
        std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_rehab-ilc"), root.join("bin/rehab-ilc"))
            .unwrap();
        std::fs::write(
            root.join("etc/rehab-ilc/rehab-ilc.toml"),
            sandbox_config(&root),
        )
        .unwrap();
        let path = format!(
            "{}:{}",
            root.join("bin").display(),
            std::env::var("PATH").unwrap_or_default()
        );
        Self {
            _dir: dir,
            root,
            work,
            path,
            serving: None,
        }
    }

    /// `word` with the system paths the guides name moved into the sandbox; another
    /// absolute path is refused (the test runs as root in CI).
    fn local(&self, word: &str) -> Result<String, String> {
        if !word.starts_with('/') {
            return Ok(word.to_string());
        }
        for system in ["/etc/rehab-ilc/", "/var/backups/rehab-ilc/"] {
            if let Some(rest) = word.strip_prefix(system) {
                return Ok(format!("{}{system}{rest}", self.root.display()));
            }
        }
        Err(format!(
            "{word}: an absolute path outside /etc/rehab-ilc/ and /var/backups/rehab-ilc/"
        ))
    }

    /// Stops the running `serve` (SIGTERM), which must have run until now.
    fn stop_serving(&mut self) -> Result<(), String> {
        let Some((mut child, out, at)) = self.serving.take() else {
            return Ok(());
        };
        if let Ok(Some(status)) = child.try_wait() {
            return Err(format!(
                "{at}: serve stopped by itself ({status}):\n{}",
                out.lock().unwrap()
            ));
        }
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(Some(status)) = child.try_wait() {
                if !status.success() {
                    return Err(format!("{at}: serve exited {status} on SIGTERM"));
                }
                return Ok(());
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                return Err(format!("{at}: serve did not stop on SIGTERM"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn command(&self, program: &str, args: &[String]) -> Command {
        let mut c = Command::new(program);
        c.args(args)
            .current_dir(&self.work)
            .env("PATH", &self.path)
            .env_remove("RUST_LOG")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        c
    }

    /// Runs `shown`; its output checked against what the document shows.
    fn run(&mut self, shown: &Shown) -> Result<String, String> {
        let at = &shown.at;
        let w = words(&shown.command).map_err(|e| format!("{at}: {e}"))?;
        // a checked `cargo install --root /usr/local` is not run: its paths stay
        let w = if w.first().is_some_and(|p| p == "cargo") && w.get(1).is_some_and(|s| s != "run") {
            w
        } else {
            w.iter()
                .map(|x| self.local(x))
                .collect::<Result<Vec<String>, String>>()
                .map_err(|e| format!("{at}: {e}"))?
        };
        let Some(program) = w.first().cloned() else {
            return Err(format!("{at}: an empty command"));
        };
        match program.as_str() {
            "cargo" => return cargo(at, &w[1..], &shown.output, self),
            "rehab-ilc" | "python3" | "curl" => {}
            other => {
                return Err(format!(
                    "{at}: `{other}` is no command the documents may show (tests/doc_commands.rs)"
                ))
            }
        }
        self.execute(at, &program, &w[1..], &shown.output)
    }

    fn execute(
        &mut self,
        at: &str,
        program: &str,
        args: &[String],
        output: &[String],
    ) -> Result<String, String> {
        let sub = args.first().map(String::as_str);
        if program == "rehab-ilc" && matches!(sub, Some("serve") | Some("restore")) {
            self.stop_serving()?;
        }
        if program == "rehab-ilc" && sub == Some("serve") {
            return self.serve(at, args);
        }
        let mut child = self
            .command(program, args)
            .spawn()
            .map_err(|e| format!("{at}: {program}: {e}"))?;
        if let Some(mut stdin) = child.stdin.take() {
            let _ = writeln!(stdin, "{PASSWORD}");
        }
        let out =
            wait_with_output(child, Duration::from_secs(300)).map_err(|e| format!("{at}: {e}"))?;
        if !out.0 {
            return Err(format!(
                "{at}: `{program} {}` failed:\n{}\n{}",
                args.join(" "),
                out.1,
                out.2
            ));
        }
        shows(output, &out.1).map_err(|e| format!("{at}: {e}"))?;
        Ok(out.1)
    }

    /// Starts `serve` in the background; returns once it serves (and its dashboard and
    /// metrics listen, if configured).
    fn serve(&mut self, at: &str, args: &[String]) -> Result<String, String> {
        let mut child = self
            .command("rehab-ilc", args)
            .spawn()
            .map_err(|e| format!("{at}: {e}"))?;
        let out = Arc::new(Mutex::new(String::new()));
        for stream in [
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn Read + Send>),
            child
                .stderr
                .take()
                .map(|s| Box::new(s) as Box<dyn Read + Send>),
        ]
        .into_iter()
        .flatten()
        {
            let out = Arc::clone(&out);
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    let mut o = out.lock().unwrap();
                    o.push_str(&line);
                    o.push('\n');
                }
            });
        }
        let no_dashboard = args.iter().any(|a| a == "--no-dashboard");
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let text = out.lock().unwrap().clone();
            let serving = text.contains("rehab-ilc serving")
                && (no_dashboard || text.contains("dashboard on http://"));
            if serving {
                break;
            }
            if let Ok(Some(status)) = child.try_wait() {
                return Err(format!("{at}: serve exited {status}:\n{text}"));
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                return Err(format!("{at}: serve did not start:\n{text}"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // a configured metrics listener binds just before the dashboard's
        let text = out.lock().unwrap().clone();
        self.serving = Some((child, out, at.to_string()));
        Ok(text)
    }
}

impl Drop for Sandbox {
    /// A `serve` still running (a failed check) is stopped with the sandbox.
    fn drop(&mut self) {
        if let Some((mut child, _, _)) = self.serving.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Copies the folder `from` to `to`.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let dest = to.join(path.file_name().unwrap());
        if path.is_dir() {
            copy_dir(&path, &dest);
        } else {
            std::fs::copy(&path, &dest).unwrap();
        }
    }
}

/// The documents' default ports, free (else another service runs here: say so).
fn default_ports_free() -> Result<(), String> {
    for port in [7447, 8080, 9464] {
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_err() {
            return Err(format!(
                "127.0.0.1:{port} is taken: the documents' commands use the default ports \
                 (7447, 8080, 9464); stop what listens there (a `serve --demo`, a zenohd)"
            ));
        }
    }
    Ok(())
}

/// The outcome (success, stdout, stderr) of `child`, killed after `limit`.
fn wait_with_output(mut child: Child, limit: Duration) -> Result<(bool, String, String), String> {
    let mut stdout = child.stdout.take();
    let mut stderr = child.stderr.take();
    let out = std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(o) = stdout.as_mut() {
            let _ = o.read_to_string(&mut s);
        }
        s
    });
    let err = std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(e) = stderr.as_mut() {
            let _ = e.read_to_string(&mut s);
        }
        s
    });
    let deadline = Instant::now() + limit;
    let status = loop {
        if let Ok(Some(status)) = child.try_wait() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            return Err(format!("still running after {} s", limit.as_secs()));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Ok((
        status.success(),
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default(),
    ))
}

/// `cargo ARGS`: `run` runs the binary; `test`, `bench` and `install` are checked.
fn cargo(
    at: &str,
    args: &[String],
    output: &[String],
    sandbox: &mut Sandbox,
) -> Result<String, String> {
    let (before, after) = match args.iter().position(|a| a == "--") {
        Some(i) => (&args[..i], &args[i + 1..]),
        None => (args, &args[args.len()..]),
    };
    let flag = |name: &str| {
        before
            .iter()
            .position(|a| a == name)
            .and_then(|i| before.get(i + 1))
            .cloned()
    };
    match before.first().map(String::as_str) {
        Some("run") => {
            let allowed = ["run", "--release", "--locked"];
            if let Some(odd) = before.iter().find(|a| !allowed.contains(&a.as_str())) {
                return Err(format!(
                    "{at}: cargo run {odd}: only --release and --locked"
                ));
            }
            sandbox.execute(at, "rehab-ilc", after, output)
        }
        Some("test") => {
            let Some(target) = flag("--test") else {
                if before.len() == 2 && before[1] == "--locked" && after.is_empty() {
                    return Ok(String::new()); // the whole suite: this run
                }
                return Err(format!("{at}: cargo test without --test names no target"));
            };
            let file = repo().join(format!("tests/{target}.rs"));
            let source = std::fs::read_to_string(&file)
                .map_err(|_| format!("{at}: no test target tests/{target}.rs"))?;
            let filter = before
                .iter()
                .skip(1)
                .filter(|a| !a.starts_with("--"))
                .find(|a| Some(a.as_str()) != Some(target.as_str()));
            if let Some(f) = filter {
                let named = source.split("fn ").skip(1).any(|rest| {
                    rest.split('(')
                        .next()
                        .is_some_and(|n| n.contains(f.as_str()))
                });
                if !named {
                    return Err(format!(
                        "{at}: tests/{target}.rs has no test matching {f:?}"
                    ));
                }
            }
            if after.iter().any(|a| a == "--ignored") && !source.contains("#[ignore") {
                return Err(format!("{at}: tests/{target}.rs has no ignored test"));
            }
            Ok(String::new())
        }
        Some("bench") => {
            let Some(target) = flag("--bench") else {
                return Err(format!("{at}: cargo bench without --bench"));
            };
            if !repo().join(format!("benches/{target}.rs")).exists() {
                return Err(format!("{at}: no bench target benches/{target}.rs"));
            }
            Ok(String::new())
        }
        Some("install") => {
            if flag("--path").as_deref() == Some(".") {
                return Ok(String::new());
            }
            let krate = before.get(1).cloned().unwrap_or_default();
            let version = flag("--version").unwrap_or_default();
            let pinned = match krate.as_str() {
                "zenohd" => lock_version("zenoh"),
                "cargo-cyclonedx" => {
                    let script =
                        std::fs::read_to_string(repo().join("deploy/sbom.sh")).unwrap_or_default();
                    script
                        .split("cargo-cyclonedx --version ")
                        .nth(1)
                        .and_then(|r| r.split_whitespace().next())
                        .map(str::to_string)
                }
                other => return Err(format!("{at}: cargo install {other}: not a pinned tool")),
            };
            if pinned.as_deref() != Some(version.as_str()) {
                return Err(format!(
                    "{at}: cargo install {krate} --version {version}, but the project pins {pinned:?}"
                ));
            }
            Ok(String::new())
        }
        other => Err(format!("{at}: cargo {other:?} is not run or checked here")),
    }
}

/// The version of package `name` in `Cargo.lock`.
fn lock_version(name: &str) -> Option<String> {
    let lock = std::fs::read_to_string(repo().join("Cargo.lock")).ok()?;
    let mut lines = lock.lines();
    while let Some(l) = lines.next() {
        if l == format!("name = \"{name}\"") {
            return lines
                .next()?
                .strip_prefix("version = \"")?
                .strip_suffix('"')
                .map(str::to_string);
        }
    }
    None
}

#[test]
fn every_command_the_documents_show_runs() {
    if let Err(e) = default_ports_free() {
        panic!("{e}");
    }
    let mut report = Vec::new();
    let mut counted = 0;
    for doc in documents() {
        let name = doc.strip_prefix(repo()).unwrap().display().to_string();
        let text = std::fs::read_to_string(&doc).unwrap();
        let shown = match commands(&name, &text) {
            Ok(s) => s,
            Err(e) => {
                report.push(e);
                continue;
            }
        };
        if shown.is_empty() {
            continue;
        }
        let mut sandbox = Sandbox::new();
        for s in &shown {
            counted += 1;
            let started = Instant::now();
            match sandbox.run(s) {
                Ok(_) => println!(
                    "{}: ok ({:.1} s) $ {}",
                    s.at,
                    started.elapsed().as_secs_f64(),
                    s.command
                ),
                Err(e) => report.push(e),
            }
        }
        if let Err(e) = sandbox.stop_serving() {
            report.push(e);
        }
    }
    assert!(counted >= 40, "only {counted} commands found");
    assert!(report.is_empty(), "{}", report.join("\n\n"));
    println!("doc commands: {counted} run or checked");
}

#[test]
fn the_checker_reads_blocks_and_matches_output() {
    let text = "x\n```console\n$ rehab-ilc schema --out x\nwrote [..]\n...\n$ curl -s a\n```\n";
    let c = commands("t.md", text).unwrap();
    assert_eq!(c.len(), 2);
    assert_eq!(c[0].at, "t.md:3");
    assert_eq!(c[0].output, vec!["wrote [..]", "..."]);
    assert!(commands("t.md", "```sh\nls\n```\n").is_err());
    assert!(shows(&["wrote [..]".into()], "a\nwrote 3 files\n").is_ok());
    assert!(shows(&["wrote [..] files".into()], "wrote 3 dirs\n").is_err());
    assert!(
        shows(&["b".into(), "a".into()], "a\nb\n").is_err(),
        "in order"
    );
    assert_eq!(
        words("a 'b c' \"d\" e").unwrap(),
        vec!["a", "b c", "d", "e"]
    );
    assert!(words("a | b").is_err());
    assert!(words("a > f").is_err());
}
