//! The coordinator of the HUGS factory: run set-up ([`setup`]: catalog → jobs → ledger, the run's
//! settings recorded and checked on resume), the ledger of a run's jobs ([`ledger`]: pending,
//! leased, committed, in an embedded crash-safe store) and the control-plane server over Zenoh
//! ([`control`]), which checks every commit's shard against its job ([`verify`]), and what a run
//! whose files live in object storage needs of the coordinator ([`bucket`]). The `hugs
//! coordinator` and `hugs run` commands (crate `hugs-cli`) drive it.

pub mod bucket;
pub mod control;
pub mod ledger;
pub mod setup;
pub mod verify;
