//! Code emission shared by `cargo xtask codegen` and the QP-layout proc-macro.
//!
//! A proc-macro crate can export only macros, so the logic lives in this plain library
//! (like `thiserror-impl`): the xtask calls it to write checked-in code, and unit tests
//! call it directly. Today it holds the pieces both emitters need: float literals that
//! round-trip exactly and compressed-column (CSC) sparsity patterns.

pub mod ocp2;

use proc_macro2::{Literal, TokenStream};
use quote::quote;

/// An `f64` literal that parses back to exactly `v` (negative values as unary minus).
///
/// # Panics
/// Never for finite `v`; non-finite values have no literal and panic (emitters validate
/// their numbers first).
pub fn float(v: f64) -> TokenStream {
    assert!(v.is_finite(), "no Rust literal for {v}");
    let lit = Literal::f64_suffixed(v.abs());
    if v.is_sign_negative() && v != 0.0 {
        quote!(-#lit)
    } else {
        quote!(#lit)
    }
}

/// A `usize` literal without suffix.
pub fn index(v: usize) -> Literal {
    Literal::usize_unsuffixed(v)
}

/// A compressed-column sparsity pattern being emitted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Csc {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Column pointers, `cols + 1` entries, starting at 0 and non-decreasing.
    pub colptr: Vec<usize>,
    /// Row index of each nonzero, strictly increasing within a column.
    pub rowind: Vec<usize>,
}

impl Csc {
    /// The pattern holding the `(row, col)` entries given (duplicates merged).
    ///
    /// # Panics
    /// When an entry lies outside `rows × cols`.
    pub fn from_entries(rows: usize, cols: usize, entries: &[(usize, usize)]) -> Csc {
        let mut e = entries.to_vec();
        assert!(
            e.iter().all(|&(r, c)| r < rows && c < cols),
            "entry outside {rows}x{cols}"
        );
        e.sort_unstable_by_key(|&(r, c)| (c, r));
        e.dedup();
        let mut colptr = vec![0; cols + 1];
        for &(_, c) in &e {
            colptr[c + 1] += 1;
        }
        for c in 0..cols {
            colptr[c + 1] += colptr[c];
        }
        Csc {
            rows,
            cols,
            colptr,
            rowind: e.into_iter().map(|(r, _)| r).collect(),
        }
    }

    /// `(row, col)` of each nonzero, in storage order.
    pub fn entries(&self) -> Vec<(usize, usize)> {
        (0..self.cols)
            .flat_map(|c| (self.colptr[c]..self.colptr[c + 1]).map(move |k| (k, c)))
            .map(|(k, c)| (self.rowind[k], c))
            .collect()
    }

    /// A struct expression `#ty { rows, cols, colptr: &[..], rowind: &[..] }`.
    pub fn to_tokens(&self, ty: &TokenStream) -> TokenStream {
        let (rows, cols) = (index(self.rows), index(self.cols));
        let colptr = self.colptr.iter().map(|&c| index(c));
        let rowind = self.rowind.iter().map(|&r| index(r));
        quote!(#ty { rows: #rows, cols: #cols, colptr: &[#(#colptr),*], rowind: &[#(#rowind),*] })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_round_trip() {
        for v in [
            0.1,
            -0.19634954084936207,
            1e-300,
            -2.0,
            0.0,
            7.63441361516796,
            f64::MAX,
        ] {
            let text = float(v).to_string().replace(' ', "").replace("f64", "");
            assert_eq!(text.parse::<f64>().ok(), Some(v), "{text}");
        }
    }

    #[test]
    fn csc_from_entries_sorts_and_merges() {
        let p = Csc::from_entries(3, 2, &[(2, 1), (0, 0), (1, 1), (2, 1), (2, 0)]);
        assert_eq!(p.colptr, [0, 2, 4]);
        assert_eq!(p.rowind, [0, 2, 1, 2]);
        assert_eq!(p.entries(), [(0, 0), (2, 0), (1, 1), (2, 1)]);
        let t = p.to_tokens(&quote!(P)).to_string();
        assert!(t.contains("colptr : & [0 , 2 , 4]"), "{t}");
    }
}
