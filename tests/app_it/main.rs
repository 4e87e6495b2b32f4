//! The integration tests that drive the review app headless (the `app` feature): one
//! binary, a module per area (the app's views, the review workflow, faults and kills).
//! `cargo test --test app_it MODULE::` runs one area.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[path = "../app_harness/mod.rs"]
mod app_harness;
#[path = "../common/mod.rs"]
mod common;

mod app;
mod faults;
mod review;
