//! Compile-time diagnostics of `qp_layout!`: each bad input is a compile error spanned on
//! the offending argument (`tests/ui/*.stderr`; regenerate with `TRYBUILD=overwrite`).

#[test]
fn bad_input_is_a_spanned_compile_error() {
    let t = trybuild::TestCases::new();
    t.compile_fail("tests/ui/*.rs");
}
