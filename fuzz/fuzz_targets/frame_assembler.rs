//! cargo fuzz target `frame_assembler`: the body in fuzz/bodies.rs (also run over the corpus by
//! tests/it/fuzz_corpora.rs).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "../bodies.rs"]
mod bodies;

fuzz_target!(|data: &[u8]| bodies::frame_assembler(data));
