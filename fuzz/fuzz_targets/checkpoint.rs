//! Fuzz target: the checkpoint decoder and its content check never panic, and allocate no
//! more than the input's size (lengths are bounded by the bytes that remain).
#![no_main]

use libfuzzer_sys::fuzz_target;
use pipeline::checkpoint::{decode, validate};

fuzz_target!(|data: &[u8]| {
    // With the trailing checksum recomputed half of the time, so that mutations reach the
    // decoder behind it.
    let mut bytes = data.to_vec();
    if data.first().is_some_and(|b| b & 1 == 1) && bytes.len() >= 8 {
        let n = bytes.len() - 8;
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in &bytes[..n] {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        bytes[n..].copy_from_slice(&h.to_le_bytes());
    }
    if let Ok((state, _)) = decode(&bytes) {
        let _ = validate(&state, 1000);
    }
});
