//! The coordinator of the HUGS factory: the control plane over Zenoh ([`control`]) and the ledger
//! of a run's jobs (pending, leased, committed)
//! in an embedded crash-safe store. The `hugs` binary (`src/main.rs`) is the command-line tool
//! built on this crate and the science crates.

pub mod control;
pub mod ledger;
pub mod setup;
pub mod stats;
