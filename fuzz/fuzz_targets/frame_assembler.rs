//! Any bytes, pushed in any split, give frames or counted rejects, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pptof::device::pmd::protocol::FrameAssembler;

fuzz_target!(|data: &[u8]| {
    let split = data.first().copied().unwrap_or(1).max(1) as usize;
    let mut a = FrameAssembler::new();
    let mut n = 0;
    for chunk in data.chunks(split) {
        n += a.push(chunk).len() as u64;
    }
    assert_eq!(n, a.stats.frames);
});
