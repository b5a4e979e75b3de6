//! The documentation as a book (issue #28, point 1): README.md, docs/ and the repository
//! files they link to are built with mkdocs (`python3 -m mkdocs`, from
//! `tests/requirements.txt`) in strict mode, so that a link to a missing file, a missing
//! `#anchor` or a page outside the book fails the build. The book's layout is written here,
//! into `target/book/`; the HTML lands in `target/book/site/` (open its `index.html`).

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Copies the files of the repository a reader of the docs may follow a link to (Markdown,
/// configuration, sources, images), without `target/` and `.git/`.
fn stage(from: &Path, to: &Path) {
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with('.') || name == "target" {
            continue;
        }
        let path = entry.path();
        let dest = to.join(&name);
        if path.is_dir() {
            std::fs::create_dir_all(&dest).unwrap();
            stage(&path, &dest);
        } else {
            std::fs::copy(&path, &dest).unwrap();
        }
    }
}

/// The book's pages in reading order: the front door, then one guide per reader, then the
/// references (every other page is listed after these, by mkdocs).
const NAV: &[(&str, &str)] = &[
    ("Home", "README.md"),
    ("Therapists", "docs/therapist.md"),
    ("Robot integrators", "docs/integrator.md"),
    ("ROS 2 robots", "docs/ros2.md"),
    ("Operators", "docs/operator.md"),
    ("Researchers", "docs/researcher.md"),
    ("The protocol", "proto/README.md"),
    ("Architecture", "ARCHITECTURE.md"),
    ("Testing", "docs/testing.md"),
    ("Performance", "docs/performance.md"),
    ("Conventions", "docs/conventions.md"),
    ("Reproduction", "docs/reproduction.md"),
    ("Hazard analysis", "docs/safety/hazards.md"),
    ("SOUP", "docs/safety/soup.md"),
    ("High availability", "deploy/ha.md"),
];

#[test]
fn the_docs_build_as_a_book_with_every_link_resolved() {
    let book = repo().join("target/book");
    let src = book.join("src");
    let _ = std::fs::remove_dir_all(&book);
    std::fs::create_dir_all(&src).unwrap();
    stage(&repo(), &src);
    for (_, page) in NAV {
        assert!(src.join(page).exists(), "the book's page {page} is missing");
    }
    let nav: String = NAV
        .iter()
        .map(|(title, page)| format!("  - {title:?}: {page:?}\n"))
        .collect();
    let config = format!(
        "site_name: rehab-ilc\ndocs_dir: {src:?}\nsite_dir: {site:?}\nuse_directory_urls: \
         false\nexclude_docs: |\n  /src/\n  /tests/\n  /benches/\n  /docs/plans/\n\
         not_in_nav: |\n  /examples/\n  /deploy/\n  /ros2/\n  /proto/\n\
         validation:\n  omitted_files: warn\n  absolute_links: warn\n  unrecognized_links: \
         warn\n  anchors: warn\nnav:\n{nav}",
        src = src.display().to_string(),
        site = book.join("site").display().to_string(),
    );
    let config_file = book.join("mkdocs.yml");
    std::fs::write(&config_file, config).unwrap();
    let out = Command::new("python3")
        .args(["-m", "mkdocs", "build", "--strict", "--config-file"])
        .arg(&config_file)
        .output()
        .expect("python3 with mkdocs (tests/requirements.txt; .ci/run installs it)");
    let log = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "mkdocs build --strict:\n{log}");
    for (_, page) in NAV {
        // a README is its folder's index page
        let html = book
            .join("site")
            .join(Path::new(&page.replace("README.md", "index.md")).with_extension("html"));
        assert!(html.exists(), "{} not built:\n{log}", html.display());
    }
    println!(
        "docs book: {} pages in {}",
        NAV.len(),
        book.join("site").display()
    );
}

/// Every screenshot the guides show is one the browser test takes (its `DOC_IMAGES`), so
/// that `REHAB_ILC_DOC_IMAGES=1 cargo test --test browser` renews them all.
#[test]
fn every_image_of_the_guides_is_taken_by_the_browser_test() {
    let browser = std::fs::read_to_string(repo().join("tests/browser.rs")).unwrap();
    let table = browser
        .split("const DOC_IMAGES")
        .nth(1)
        .and_then(|t| t.split("];").next())
        .expect("tests/browser.rs has its DOC_IMAGES table");
    let mut images: Vec<String> = std::fs::read_dir(repo().join("docs/images"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    images.sort();
    assert!(!images.is_empty());
    for image in &images {
        assert!(
            table.contains(&format!("\"{image}\"")),
            "docs/images/{image} is not taken by tests/browser.rs (DOC_IMAGES)"
        );
        let shot = table
            .lines()
            .find(|l| l.contains(&format!("\"{image}\"")))
            .and_then(|l| l.split('"').nth(1))
            .unwrap_or_default()
            .to_string();
        assert!(
            browser.contains(&format!("screenshot(&c, \"{shot}\")")),
            "DOC_IMAGES names {shot:?}, which tests/browser.rs never takes"
        );
    }
}
