#!/usr/bin/env bash
# Regenerates the software bill of materials (CycloneDX JSON) of rehab-ilc from Cargo.lock:
# docs/safety/sbom.cdx.json, the SOUP list of docs/safety/soup.md. tests/safety_file.rs checks
# that it matches Cargo.lock; run this after every change of Cargo.lock and commit the result.
#
# Needs cargo-cyclonedx (`cargo install cargo-cyclonedx --version 0.5.10 --locked`).
#   --target all         every platform's dependencies, as Cargo.lock holds them (not only
#                        this machine's), so the file does not depend on where it is made
#   --spec-version 1.5   CycloneDX 1.5
# The timestamp is the time of the last commit of Cargo.lock (SOURCE_DATE_EPOCH; that also
# leaves out the random serial number), so regenerating an unchanged Cargo.lock changes nothing
# but the checkout's path in the bom-refs.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! cargo cyclonedx --version >/dev/null 2>&1; then
    echo "cargo-cyclonedx is missing: cargo install cargo-cyclonedx --version 0.5.10 --locked" >&2
    exit 1
fi
if [ -z "${SOURCE_DATE_EPOCH:-}" ]; then
    SOURCE_DATE_EPOCH=$(git log -1 --format=%ct -- Cargo.lock 2>/dev/null || true)
    SOURCE_DATE_EPOCH=${SOURCE_DATE_EPOCH:-$(date +%s)}
fi
export SOURCE_DATE_EPOCH

# cargo-cyclonedx writes next to Cargo.toml; the name is sbom.cdx.json
cargo cyclonedx --quiet --format json --target all --spec-version 1.5 --override-filename sbom.cdx
mv sbom.cdx.json docs/safety/sbom.cdx.json
echo "wrote docs/safety/sbom.cdx.json"
