//! Fuzz target: the model-file loader (every template) returns a value or an error, never
//! panics; a linear file that loads also resolves its default settings, grid and automaton,
//! and a contract file its nominal proxy and automaton.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pipeline::linear::{self, Overrides, Settings};
use scenarios::AnyModelFile;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let parsed = AnyModelFile::parse(text, "fuzz.toml");
        if let Ok(AnyModelFile::Contract(file)) = &parsed {
            let _ = file.case.system();
            if file.case.regions.len() <= 6 {
                let _ = pipeline::surrogate::automaton(&file.case);
            }
        }
        if let Ok(AnyModelFile::Linear(file)) = parsed {
            if let Ok(settings) = Settings::resolve(&file, &Overrides::default()) {
                // Cheap steps only: no operator is built.
                let _ = linear::grid(&file, &settings);
                let _ = linear::inputs(&file);
                let _ = linear::output_axes(&file);
                let _ = linear::grid_std_devs(&file, &settings);
            }
            if file.regions.len() <= 6 {
                let _ = linear::automaton(&file);
            }
        }
    }
});
