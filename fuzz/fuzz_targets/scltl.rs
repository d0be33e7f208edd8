//! Fuzz target: the scLTL parser and the DFA construction never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if text.len() > 512 {
            return;
        }
        if let Ok(formula) = synth::scltl::Formula::parse(text) {
            let props = formula.propositions();
            if props.len() <= 4 {
                let _ = synth::dfa::Dfa::from_formula_text(text, &props);
            }
        }
    }
});
