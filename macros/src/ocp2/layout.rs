//! The layout of one OCP 2 QP: the typed structure, its sizes, and the P and A entries
//! with the data each value comes from (`Src`), in compressed-column order.

use proc_macro2::TokenStream;
use quote::quote;

use crate::{Csc, index};
use smooth_mpc_ocp_structure::Ocp2Structure;

/// A validated `qp_layout!` invocation: the type to emit and the one structure
/// ([`Ocp2Structure`], the runtime's own) it is specialised for. The macro has no syntax
/// for general rows or whole stage costs: its structures have none.
#[derive(Debug, Clone)]
pub struct Named {
    /// Name of the emitted type.
    pub name: syn::Ident,
    /// The structure.
    pub structure: Ocp2Structure,
}

/// Where an entry's value comes from; `k` is the stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Src {
    One,
    NegOne,
    /// −Ā_k[r, c].
    NegAbar(usize, usize, usize),
    /// −B_k[r, c].
    NegB(usize, usize, usize),
    /// ±K_k[j, i].
    K(usize, usize, usize, bool),
    /// L[r, c] of the terminal factor.
    L(usize, usize),
    /// Stage Hessian x–x block (r ≤ c).
    Hxx(usize, usize, usize),
    /// Stage Hessian x–v block, state i, input j.
    Hxv(usize, usize, usize),
    /// Stage Hessian v–v diagonal.
    Hvv(usize),
    /// Terminal Hessian (r ≤ c).
    Term(usize, usize),
}

impl Src {
    /// The same source with its stage index made relative to `stage` (for periodicity).
    pub(super) fn relative(self, stage: usize) -> (Src, isize) {
        let d = |k: usize| k as isize - stage as isize;
        match self {
            Src::NegAbar(k, r, c) => (Src::NegAbar(0, r, c), d(k)),
            Src::NegB(k, r, c) => (Src::NegB(0, r, c), d(k)),
            Src::K(k, j, i, s) => (Src::K(0, j, i, s), d(k)),
            Src::Hxx(k, r, c) => (Src::Hxx(0, r, c), d(k)),
            Src::Hxv(k, i, j) => (Src::Hxv(0, i, j), d(k)),
            other => (other, 0),
        }
    }

    pub(super) fn tokens(self, feedback: bool) -> TokenStream {
        let ix = |v: usize| index(v);
        match self {
            Src::One => quote!(1.0),
            Src::NegOne => quote!(-1.0),
            Src::NegAbar(_, r, c) => {
                let (r, c) = (ix(r), ix(c));
                if feedback {
                    quote!(-abar[(#r, #c)])
                } else {
                    quote!(-d.a[k][(#r, #c)])
                }
            }
            Src::NegB(_, r, c) => {
                let (r, c) = (ix(r), ix(c));
                quote!(-d.b[k][(#r, #c)])
            }
            Src::K(_, j, i, pos) => {
                let (j, i) = (ix(j), ix(i));
                if pos {
                    quote!(d.k[k][(#j, #i)])
                } else {
                    quote!(-d.k[k][(#j, #i)])
                }
            }
            Src::L(r, c) => {
                let (r, c) = (ix(r), ix(c));
                quote!(d.terminal_factor[(#r, #c)])
            }
            Src::Hxx(_, r, c) => {
                let (rr, cc) = (ix(r), ix(c));
                match (feedback, r == c) {
                    (false, _) => quote!(2.0 * d.q[#rr]),
                    (true, true) => quote!(2.0 * (d.q[#rr] + hxx[(#rr, #cc)])),
                    (true, false) => quote!(2.0 * hxx[(#rr, #cc)]),
                }
            }
            Src::Hxv(_, i, j) => {
                let (i, j) = (ix(i), ix(j));
                quote!(2.0 * rk[(#j, #i)])
            }
            Src::Hvv(j) => {
                let j = ix(j);
                quote!(2.0 * d.r[#j])
            }
            Src::Term(r, c) => {
                let (r, c) = (ix(r), ix(c));
                quote!(2.0 * d.terminal_p[(#r, #c)])
            }
        }
    }
}

/// The entries of A and P with their sources, in the order of the layout that
/// [`Ocp2Structure`]'s bookkeeping defines (the runtime's assembler writes the same).
pub(super) trait Entries {
    fn a_entries(&self) -> Vec<(usize, usize, Src)>;
    fn p_entries(&self) -> Vec<(usize, usize, Src)>;
}

impl Entries for Ocp2Structure {
    fn a_entries(&self) -> Vec<(usize, usize, Src)> {
        let (nx, nu) = (self.nx, self.nu);
        let mut e = Vec::new();
        if !self.initial_cone {
            for i in 0..nx {
                e.push((i, self.x_col(0) + i, Src::One));
            }
        }
        for k in 0..self.n {
            let row = self.dyn_row(k);
            for r in 0..nx {
                e.push((row + r, self.x_col(k + 1) + r, Src::One));
                for c in 0..nx {
                    e.push((row + r, self.x_col(k) + c, Src::NegAbar(k, r, c)));
                }
                for c in 0..nu {
                    e.push((row + r, self.v_col(k) + c, Src::NegB(k, r, c)));
                }
            }
        }
        for k in 1..=self.n {
            for (t, &i) in self.state_bounds.iter().enumerate() {
                let row = self.xb_row(k) + 2 * t;
                e.push((row, self.x_col(k) + i, Src::One));
                e.push((row + 1, self.x_col(k) + i, Src::NegOne));
            }
        }
        for k in 0..self.n {
            for (t, &j) in self.input_bounds.iter().enumerate() {
                let row = self.ub_row(k) + 2 * t;
                e.push((row, self.v_col(k) + j, Src::One));
                e.push((row + 1, self.v_col(k) + j, Src::NegOne));
                if self.feedback {
                    for i in 0..nx {
                        e.push((row, self.x_col(k) + i, Src::K(k, j, i, true)));
                        e.push((row + 1, self.x_col(k) + i, Src::K(k, j, i, false)));
                    }
                }
            }
        }
        if self.terminal_slack {
            e.push((self.slack_row(), self.sigma_col(), Src::NegOne));
        }
        if self.initial_cone {
            for i in 0..nx {
                e.push((self.soc_init_row() + 1 + i, self.x_col(0) + i, Src::One));
            }
        }
        if self.terminal {
            let row = self.soc_term_row();
            if self.terminal_slack {
                e.push((row, self.sigma_col(), Src::NegOne));
            }
            for r in 0..nx {
                for c in 0..nx {
                    e.push((row + 1 + r, self.x_col(self.n) + c, Src::L(r, c)));
                }
            }
        }
        e
    }

    fn p_entries(&self) -> Vec<(usize, usize, Src)> {
        let (nx, nu) = (self.nx, self.nu);
        let mut e = Vec::new();
        for k in 0..self.n {
            let (xc, vc) = (self.x_col(k), self.v_col(k));
            for c in 0..nx {
                if self.feedback {
                    for r in 0..=c {
                        e.push((xc + r, xc + c, Src::Hxx(k, r, c)));
                    }
                } else {
                    e.push((xc + c, xc + c, Src::Hxx(k, c, c)));
                }
            }
            for j in 0..nu {
                if self.feedback {
                    for i in 0..nx {
                        e.push((xc + i, vc + j, Src::Hxv(k, i, j)));
                    }
                }
                e.push((vc + j, vc + j, Src::Hvv(j)));
            }
        }
        let xc = self.x_col(self.n);
        for c in 0..nx {
            for r in 0..=c {
                e.push((xc + r, xc + c, Src::Term(r, c)));
            }
        }
        e
    }
}

/// A CSC pattern with the value source of every nonzero, in storage order.
pub(super) struct Sourced {
    pub(super) csc: Csc,
    pub(super) src: Vec<Src>,
}

pub(super) fn to_csc(rows: usize, cols: usize, mut entries: Vec<(usize, usize, Src)>) -> Sourced {
    entries.sort_by_key(|&(r, c, _)| (c, r));
    let csc = Csc::from_entries(
        rows,
        cols,
        &entries.iter().map(|&(r, c, _)| (r, c)).collect::<Vec<_>>(),
    );
    Sourced {
        src: entries.into_iter().map(|(_, _, s)| s).collect(),
        csc,
    }
}

/// The patterns of `P` and `A` as `(colptr, rowind)`, for tests of the emitter itself
/// (of the structures the macro takes: no general rows, no whole stage costs).
pub fn patterns(s: &Ocp2Structure) -> (Csc, Csc) {
    let sz = s.sizes();
    (
        to_csc(sz.n_var, sz.n_var, s.p_entries()).csc,
        to_csc(sz.n_con, sz.n_var, s.a_entries()).csc,
    )
}
