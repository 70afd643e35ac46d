//! The model.yaml loader never panics: thousands of random and mutated documents each give
//! a spec or a `SpecError`, and an error's message names the file.

use std::path::Path;

use proptest::prelude::*;
use smooth_mpc_codegen::spec;

fn valid() -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    std::fs::read_to_string(root.join("models/three_link_planar/model.yaml")).expect("model.yaml")
}

fn check(text: &str) -> Result<(), TestCaseError> {
    let path = Path::new("models/fuzz/model.yaml");
    match spec::parse(text, path, "three_link_planar") {
        Ok(_) => {}
        Err(e) => {
            let msg = e.to_string();
            prop_assert!(msg.contains("model.yaml"), "error without the file: {msg}");
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    /// Arbitrary text.
    #[test]
    fn random_text_never_panics(text in "(?s).{0,400}") {
        check(&text)?;
    }

    /// The real model with one line replaced, deleted or duplicated, or one character
    /// changed: YAML that is almost right is the common case.
    #[test]
    fn mutated_models_never_panic(
        line in 0usize..60,
        op in 0u8..4,
        at in 0usize..2000,
        c in proptest::char::any(),
        replacement in "[ -~]{0,40}",
    ) {
        let text = valid();
        let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
        let i = line % lines.len();
        match op {
            0 => lines[i] = replacement,
            1 => {
                lines.remove(i);
            }
            2 => {
                let l = lines[i].clone();
                lines.insert(i, l);
            }
            _ => {
                let mut chars: Vec<char> = lines[i].chars().collect();
                if !chars.is_empty() {
                    let j = at % chars.len();
                    chars[j] = c;
                }
                lines[i] = chars.into_iter().collect();
            }
        }
        check(&lines.join("\n"))?;
    }

    /// Numbers in the bounds replaced by arbitrary expressions and values.
    #[test]
    fn arbitrary_numbers_never_panic(expr in "[-+*/()0-9a-zA-Z_. ]{0,30}", value in any::<f64>()) {
        let text = valid()
            .replacen("-pi/16", &expr, 1)
            .replacen("pi/16", &format!("{value:e}"), 1);
        check(&text)?;
    }
}
