//! The HUGS worker: a supervisor that claims jobs from the coordinator over Zenoh and runs them
//! through four kinds of stage process — prior, optimize (one per core by default), filter
//! (MuJoCo lift test) and sink (Parquet shard) — that hand fixed-size `#[repr(C)]` batches to
//! each other through iceoryx2 shared memory. A stage that dies is restarted and the jobs it had
//! in hand are dispatched again; the rows are deterministic, so the shard is the same. A run in a
//! bucket is read through a local cache of its files ([`bucket`]).

pub mod bucket;
pub mod context;
pub mod ipc;
pub mod stages;
pub mod supervisor;
