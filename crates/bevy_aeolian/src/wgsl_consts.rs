//! Reading a shader's `const` values in unit tests, so the WGSL copies of the model's
//! constants are checked against the Rust ones (an edit to one side only would make a GPU
//! pass drift from its CPU twin only where that constant matters).

/// The value of `const NAME: T = V;` in `src` (`file` names it in the panic): decimal,
/// exponent or `0x` hex literals, with or without the `u` / `i` suffix.
pub(crate) fn wgsl_const(src: &str, file: &str, name: &str) -> f64 {
    let line = src.lines().find(|l| l.starts_with(&format!("const {name}:"))).unwrap_or_else(|| panic!("no const {name} in {file}"));
    let v = line.split('=').nth(1).expect("a value").split(';').next().expect("a value").trim();
    let v = v.trim_end_matches(['u', 'i']);
    match v.strip_prefix("0x") {
        Some(hex) => u64::from_str_radix(hex, 16).unwrap_or_else(|e| panic!("{file}: {name} = {v}: {e}")) as f64,
        None => v.parse().unwrap_or_else(|e| panic!("{file}: {name} = {v}: {e}")),
    }
}
