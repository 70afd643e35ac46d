//! Names a model may take: identifiers in Rust and Python, the reserved task names and
//! keywords, and the problem with a model's module name.

/// Whether `s` is a valid Rust/Python identifier in ASCII (not checking keywords).
pub fn is_identifier(s: &str) -> bool {
    let mut c = s.chars();
    s != "_"
        && matches!(c.next(), Some(ch) if ch.is_ascii_alphabetic() || ch == '_')
        && c.all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
}

/// Task names the command line gives a meaning of its own.
pub const RESERVED_TASKS: &[&str] = &["reach", "track", "goal", "reference"];

/// Rust's strict and reserved keywords (edition 2024): none of them can name a module or a
/// field (`self`, `Self`, `super` and `crate` not even as raw identifiers).
pub const RUST_KEYWORDS: &[&str] = &[
    "as", "async", "await", "break", "const", "continue", "crate", "dyn", "else", "enum", "extern",
    "false", "fn", "for", "gen", "if", "impl", "in", "let", "loop", "match", "mod", "move", "mut",
    "pub", "ref", "return", "self", "Self", "static", "struct", "super", "trait", "true", "type",
    "unsafe", "use", "where", "while", "abstract", "become", "box", "do", "final", "macro",
    "override", "priv", "try", "typeof", "unsized", "virtual", "yield",
];

/// Python's keywords: a parameter is read in `model.py` as `p.<name>`, which they cannot be.
pub const PYTHON_KEYWORDS: &[&str] = &[
    "False", "None", "True", "and", "as", "assert", "async", "await", "break", "class", "continue",
    "def", "del", "elif", "else", "except", "finally", "for", "from", "global", "if", "import",
    "in", "is", "lambda", "nonlocal", "not", "or", "pass", "raise", "return", "try", "while",
    "with", "yield",
];

/// Why `name` cannot be the Rust module of a model (`None`: it can).
pub fn module_name_problem(name: &str) -> Option<String> {
    if !is_identifier(name) {
        let fixed: String = name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        Some(format!(
            "`{name}` cannot name the model's Rust module: use ASCII letters, digits and `_`, not starting with a digit (e.g. `{fixed}`); rename the folder and `name`"
        ))
    } else if RUST_KEYWORDS.contains(&name) {
        Some(format!(
            "`{name}` is a Rust keyword and cannot name the model's Rust module (e.g. `{name}_robot`); rename the folder and `name`"
        ))
    } else {
        None
    }
}
