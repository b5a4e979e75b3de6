//! The checked-in JSON Schemas in `proto/` are the ones generated from the Rust types.
//! Regenerate with `cargo run -- schema --out proto`.

#[test]
fn proto_schemas_are_current() {
    for (name, text) in rehab_ilc::schema::all() {
        let path = format!("{}/proto/{name}", env!("CARGO_MANIFEST_DIR"));
        let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            on_disk == text,
            "{path} is stale: run `cargo run -- schema --out proto`"
        );
    }
}

#[test]
fn example_problem_validates_against_the_types() {
    let text = include_str!("../proto/examples/step-aoilc.json");
    let p = rehab_ilc::problem::parse_problem(text).unwrap();
    p.prepare().unwrap();
}
