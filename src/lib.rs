//! rehab-ilc: iterative learning control for a robot-held leg-press plate.
//!
//! Layers (see `ARCHITECTURE.md`): [`model`] and [`solver`] are pure mathematics, [`law`]
//! implements the paper's learning laws on top of them, [`problem`] is the offline JSON
//! problem format of `rehab-ilc step`; [`station`] holds the
//! station rules, [`accounts`] the dashboard's accounts, [`storage`] the database;
//! [`host`] runs the stations on their tasks, [`service`] (Zenoh) and [`dashboard`] (HTTP)
//! are thin adapters over it, and [`app`] wires them together (the composition root).

pub mod accounts;
pub mod app;
pub mod dashboard;
pub mod exporter;
pub mod host;
pub mod law;
pub mod limits;
pub mod metrics;
pub mod model;
pub mod plant;
pub mod problem;
pub mod protocol;
pub mod reference;
pub mod robot;
pub mod ros2;
pub mod schema;
pub mod service;
pub mod signal;
pub mod solver;
pub mod station;
pub mod storage;
pub mod study;
pub mod telemetry;
