//! Unit tests of the certified-bound search (outside `bounds.rs`, so the search's source,
//! which keys the bounds files, is the module file alone).

use super::*;

#[test]
fn spectral_upper_is_sound_and_tight() {
    let mut rng = SplitMix64(3);
    for _ in 0..500 {
        let (r, c) = (
            1 + (rng.next_f64() * 6.0) as usize,
            1 + (rng.next_f64() * 6.0) as usize,
        );
        let m = DMatrix::from_fn(r, c, |_, _| {
            if rng.next_f64() < 0.3 {
                0.0
            } else {
                rng.next_f64()
            }
        });
        let exact = m.clone().singular_values().max();
        let ub = spectral_upper(&m);
        assert!(ub >= exact, "{ub} < {exact}");
        assert!(ub <= exact * (1.0 + 1e-3) + 1e-300, "{ub} loose vs {exact}");
    }
}

#[test]
fn enclosure_bound_holds_for_every_member_matrix() {
    let mut rng = SplitMix64(5);
    for _ in 0..300 {
        let (r, c) = (
            1 + (rng.next_f64() * 5.0) as usize,
            1 + (rng.next_f64() * 5.0) as usize,
        );
        let sp = Sparsity {
            rows: r,
            cols: c,
            colind: (0..=c).map(|j| j * r).collect(),
            row: (0..c).flat_map(|_| 0..r).collect(),
        };
        let vals: Vec<Interval> = (0..r * c)
            .map(|_| {
                let m = 4.0 * rng.next_f64() - 2.0;
                let w = rng.next_f64() * rng.next_f64();
                Interval::new(m - w, m + w)
            })
            .collect();
        let ub = enclosure_norm_upper(&vals, &sp);
        for _ in 0..50 {
            let picked: Vec<f64> = vals
                .iter()
                .map(|v| v.lo + rng.next_f64() * (v.hi - v.lo))
                .collect();
            let n = dense(&picked, &sp).singular_values().max();
            assert!(n <= ub, "{n} > {ub}");
        }
    }
}

#[test]
fn rounding_goes_the_asked_way() {
    for v in [0.8781234567, 123456.789, 3.0e-7, 1.0] {
        assert!(round_sig(v, 6, true) >= v);
        assert!(round_sig(v, 6, false) <= v);
    }
    assert_eq!(round_sig(0.87812345, 6, true), 0.878124);
}

/// A Hessian that is identically zero (x' = u) certifies (0)^½ inflated by one ulp, a
/// subnormal: its rounding must stay that number, not NaN (it made codegen panic).
#[test]
fn rounding_keeps_subnormal_and_tiny_values_finite() {
    for v in [
        0.0f64.next_up(),
        f64::MIN_POSITIVE,
        f64::MIN_POSITIVE * 3.0,
        1e-300,
        1e300,
    ] {
        for up in [true, false] {
            let r = round_sig(v, 6, up);
            assert!(r.is_finite(), "round_sig({v:e}, {up}) = {r}");
            assert!(if up { r >= v } else { r <= v }, "{v:e} → {r:e}");
        }
    }
}
