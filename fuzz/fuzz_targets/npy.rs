//! The NPY reader rejects malformed files with an error, never a panic or a huge allocation.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = pptof::io::npy::parse(data, std::path::Path::new("fuzz.npy"));
});
