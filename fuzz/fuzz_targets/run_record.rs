#![no_main]
//! Coverage-guided fuzzing of one reader; see `fuzz/src/targets.rs`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| time_to_label_fuzz::run("run_record", data));
