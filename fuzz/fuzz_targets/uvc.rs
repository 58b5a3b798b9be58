//! The V4L2 raw-frame decoder takes any buffer.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let w = 1 + data.first().copied().unwrap_or(0) as usize % 64;
    let rows = 2 + data.get(1).copied().unwrap_or(0) as usize % 8;
    let _ = pptof::device::pmd::uvc::decode(data, w, rows, 0, 0);
});
