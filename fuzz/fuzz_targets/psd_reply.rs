//! The delayer's reply parser takes any bytes without panicking.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pptof::device::psd::{parse_reply, Command};

fuzz_target!(|data: &[u8]| {
    for cmd in [Command::ReadDelay, Command::SetDelay(12_340), Command::ReadMaxDelay] {
        let _ = parse_reply(&cmd, data);
    }
});
