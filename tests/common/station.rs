//! Stations and their store, for the tests of station behaviour. This is the tests'
//! composition root for storage: the only place that names the product's concrete store; the
//! tests get it through the storage traits.

use std::path::Path;

use rehab_ilc::limits::InputLimits;
use rehab_ilc::station::{Station, StationConfig, StationId, StationSpec};
use rehab_ilc::storage::{AccountStore, SqliteStore, Store};

/// The store at `db` (a database file; created if missing), seen through the storage traits.
pub fn store(db: &Path) -> impl Store + AccountStore + 'static {
    SqliteStore::open(db).unwrap()
}

/// The default configuration of station `id` for patient `patient`.
pub fn spec(id: &str, patient: &str) -> StationSpec {
    StationSpec::new(StationId::parse(id).unwrap(), patient)
}

/// Opens station `spec` within the paper's device limits on `store`.
pub fn open_on(spec: StationSpec, store: &mut dyn Store) -> Station {
    let device = InputLimits::paper();
    Station::open(StationConfig::new(spec, &device).unwrap(), &device, store).unwrap()
}

/// Opens station `spec` within the paper's device limits on the store at `db`.
pub fn open(spec: StationSpec, db: &Path) -> (Station, impl Store + AccountStore + 'static) {
    let mut store = store(db);
    let station = open_on(spec, &mut store);
    (station, store)
}

/// The store at `db` (created if missing) with its patients' interface too, for tests that
/// start and end the clinic's sessions.
pub fn clinic_store(db: &Path) -> impl Store + rehab_ilc::storage::PatientStore + 'static {
    SqliteStore::open(db).unwrap()
}
