#![no_main]

// The entry point is shared with the stable property tests; see its docs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hippo_replay::fuzz::snapshot(data);
});
