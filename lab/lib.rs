//! Experiments on the HUGS science crates, as examples (`cargo run --release -p hugs-lab --example
//! NAME`), so that no science crate depends on another only for its experiments:
//!
//! - `quality`: the lift test's success tables per hand and mode on the built-in objects;
//! - `given_wrists`: attempts started from the wrists of grasps that held, against the heuristic;
//! - `diagnose`: one lift test step by step (contacts, forces, the object's motion);
//! - `surface_report`: what the optimizer sees of a hand (surface points, pads, sphere proxies).
