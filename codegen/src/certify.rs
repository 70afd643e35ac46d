//! A model's three certified bounds — l1 ≥ sup ‖∂f/∂x‖₂, l2 ≥ sup ‖∂f/∂u‖₂, η_R (Lemma 2)
//! — searched by [`crate::bounds::certify`], or reused from the model's bounds file
//! `ir/<name>.bounds.json` beside its IR while nothing they depend on has changed.
//!
//! **The key.** A bounds file records a key: a hash of the model's IR text (every
//! expression), the box and parameter values the search ran over, the search's constants
//! and seeds, and the source of the code that computes them (`bounds.rs`, `interval.rs`,
//! `ir.rs`, this file, compiled in; their unit tests left out). A file whose key matches
//! is what the search would find again (the search is deterministic: seeded), so stage 2
//! takes it instead of running the search, which is most of the codegen's time (tens of
//! seconds to minutes per model); any change to an expression, a bound of model.yaml or
//! the search itself changes the key, and the search runs. The stale-code test compares
//! the bounds file as it compares the Rust, so a stale key fails it; `cargo test -p
//! smooth-mpc-codegen --test fresh -- --ignored` runs the search for every model and
//! compares with the files.

use anyhow::{Context, Result, anyhow, bail};
use serde_json::{Value, json};

use crate::bounds::{self, Bound, Domain, NormKind, Slope};
use crate::interval::Interval;
use crate::ir::Ir;
use crate::spec::ModelSpec;

/// What the bounds depend on beside the IR and the box: the code that computes them.
const SEARCH_SOURCES: [&str; 4] = [
    include_str!("bounds.rs"),
    include_str!("interval.rs"),
    include_str!("ir.rs"),
    include_str!("certify.rs"),
];

/// The three bounds of a model and the text of its bounds file.
#[derive(Debug, Clone)]
pub struct ModelBounds {
    /// l1, l2, η_R.
    pub bounds: [Bound; 3],
    /// `ir/<name>.bounds.json`: the key and the bounds.
    pub file: String,
    /// Whether the bounds came from the file given (the search did not run).
    pub reused: bool,
}

/// The box of `spec` with its parameter values `params`.
pub fn domain<'a>(spec: &ModelSpec, params: &'a [f64]) -> Domain<'a> {
    let iv = |lo: &[f64], hi: &[f64]| -> Vec<Interval> {
        lo.iter()
            .zip(hi)
            .map(|(&l, &h)| Interval::new(l, h))
            .collect()
    };
    Domain {
        x: iv(&spec.state_min, &spec.state_max),
        u: iv(&spec.input_min, &spec.input_max),
        p: params,
    }
}

/// The key of the bounds of `ir_text` over `dom` (32 hex digits).
pub fn key(ir_text: &str, dom: &Domain<'_>) -> String {
    let mut h = [
        Fnv::new(0xcbf2_9ce4_8422_2325),
        Fnv::new(0x6c62_272e_07bb_0142),
    ];
    let mut feed = |bytes: &[u8]| {
        for f in &mut h {
            f.write(bytes);
            // A separator, so that no two different feeds hash alike by concatenation.
            f.write(&(bytes.len() as u64).to_le_bytes());
        }
    };
    for src in SEARCH_SOURCES {
        // The code, not its unit tests (an edited test leaves every bound as it was).
        let code = src.find("\n#[cfg(test)]").map_or(src, |end| &src[..end]);
        feed(code.as_bytes());
    }
    let constants = [
        bounds::REL_TOL.to_bits(),
        bounds::MAX_BOXES as u64,
        bounds::GREEDY_BOXES as u64,
        bounds::SAMPLES as u64,
    ];
    for c in constants {
        feed(&c.to_le_bytes());
    }
    feed(ir_text.as_bytes());
    for i in dom.x.iter().chain(&dom.u) {
        feed(&i.lo.to_bits().to_le_bytes());
        feed(&i.hi.to_bits().to_le_bytes());
    }
    for p in dom.p {
        feed(&p.to_bits().to_le_bytes());
    }
    format!("{:016x}{:016x}", h[0].0, h[1].0)
}

/// FNV-1a, 64 bits (two of them with different offsets make the key).
struct Fnv(u64);

impl Fnv {
    fn new(offset: u64) -> Self {
        Fnv(offset)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

const NAMES: [&str; 3] = ["l1", "l2", "eta_R"];

/// The bounds of `spec` from its IR: those of `cached` (the bounds file's text) when its
/// key is this IR's and box's, else searched (the three on separate threads).
///
/// # Errors
/// A bound that cannot be certified, an IR without the functions, or a `cached` text that
/// is not a bounds file (naming `shown`, its path).
pub fn model_bounds(
    spec: &ModelSpec,
    ir: &Ir,
    ir_text: &str,
    cached: Option<&str>,
    shown: &str,
) -> Result<ModelBounds> {
    let params: Vec<f64> = spec.parameters.iter().map(|(_, v)| *v).collect();
    let dom = domain(spec, &params);
    let key = key(ir_text, &dom);
    if let Some(text) = cached
        && let Some(bounds) = read(text, &key).with_context(|| format!("reading {shown}"))?
    {
        return Ok(ModelBounds {
            file: file_text(&spec.name, &key, &bounds),
            bounds,
            reused: true,
        });
    }
    let hessians = ir.function("hessians", spec.nx())?;
    let slope_x = Slope {
        hessians,
        offset: 0,
    };
    let slope_u = Slope {
        hessians,
        offset: spec.nx(),
    };
    let certify = |fname: &str,
                   n_out: usize,
                   kind: NormKind,
                   slope: Option<&Slope<'_>>,
                   seed: u64|
     -> Result<Bound> {
        let fun = ir.function(fname, n_out)?;
        bounds::certify(fun, kind, &dom, slope, seed)
            .with_context(|| format!("model `{}`", spec.name))
    };
    // The three bounds are independent: certify them on separate threads.
    let (l1, l2, eta_r) = std::thread::scope(|s| {
        let l1 = s.spawn(|| certify("jac_x", 1, NormKind::Spectral, Some(&slope_x), 1));
        let l2 = s.spawn(|| certify("jac_u", 1, NormKind::Spectral, Some(&slope_u), 2));
        let eta_r = certify("hessians", spec.nx(), NormKind::RootSumSquares, None, 3);
        let join = |h: std::thread::ScopedJoinHandle<'_, Result<Bound>>| {
            h.join()
                .unwrap_or_else(|_| Err(anyhow!("bound certification panicked")))
        };
        (join(l1), join(l2), eta_r)
    });
    let bounds = [l1?, l2?, eta_r?];
    Ok(ModelBounds {
        file: file_text(&spec.name, &key, &bounds),
        bounds,
        reused: false,
    })
}

/// The bounds file's text (pretty JSON, exact floats, a final newline).
fn file_text(model: &str, key: &str, b: &[Bound; 3]) -> String {
    let bound = |b: &Bound| {
        json!({
            "certified": b.certified,
            "sampled": b.sampled,
            "boxes": b.boxes,
            "tight": b.tight,
        })
    };
    let v = json!({
        "model": model,
        "note": "Certified bounds of generated/<model>.rs, reused by `cargo xtask codegen` while `key` matches (codegen/src/certify.rs). Not hand-edited.",
        "key": key,
        "l1": bound(&b[0]),
        "l2": bound(&b[1]),
        "eta_R": bound(&b[2]),
    });
    let mut s = serde_json::to_string_pretty(&v).unwrap_or_default();
    s.push('\n');
    s
}

/// The bounds of a bounds file when its key is `key` (`None` when it is another's).
fn read(text: &str, key: &str) -> Result<Option<[Bound; 3]>> {
    let v: Value = serde_json::from_str(text).context("not JSON")?;
    if v.get("key").and_then(Value::as_str) != Some(key) {
        return Ok(None);
    }
    let mut out = [Bound {
        certified: 0.0,
        sampled: 0.0,
        boxes: 0,
        tight: false,
    }; 3];
    for (b, name) in out.iter_mut().zip(NAMES) {
        let f = |field: &str| {
            v.get(name)
                .and_then(|o| o.get(field))
                .ok_or_else(|| anyhow!("field `{name}.{field}` missing"))
        };
        let num = |field: &str| -> Result<f64> {
            f(field)?
                .as_f64()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| anyhow!("field `{name}.{field}` is not a finite number ≥ 0"))
        };
        *b = Bound {
            certified: num("certified")?,
            sampled: num("sampled")?,
            boxes: f("boxes")?
                .as_u64()
                .ok_or_else(|| anyhow!("field `{name}.boxes` is not a count"))?
                as usize,
            tight: f("tight")?
                .as_bool()
                .ok_or_else(|| anyhow!("field `{name}.tight` is not true or false"))?,
        };
        if b.certified < b.sampled {
            bail!(
                "field `{name}`: certified {} is below the sampled {}: not a bound",
                b.certified,
                b.sampled
            );
        }
    }
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dom(p: &[f64]) -> Domain<'_> {
        Domain {
            x: vec![Interval::new(-1.0, 1.0)],
            u: vec![Interval::new(0.0, 2.0)],
            p,
        }
    }

    fn b(c: f64) -> Bound {
        Bound {
            certified: c,
            sampled: 0.5 * c,
            boxes: 17,
            tight: true,
        }
    }

    #[test]
    fn the_key_changes_with_the_ir_the_box_and_the_parameters() {
        let k = key("ir", &dom(&[1.0]));
        assert_eq!(k.len(), 32);
        assert_eq!(k, key("ir", &dom(&[1.0])), "deterministic");
        assert_ne!(k, key("ir ", &dom(&[1.0])));
        assert_ne!(k, key("ir", &dom(&[1.0 + f64::EPSILON])));
        let mut d = dom(&[1.0]);
        d.u[0] = Interval::new(0.0, 2.5);
        assert_ne!(k, key("ir", &d));
    }

    #[test]
    fn a_file_round_trips_exactly_and_another_key_is_not_read() {
        let bounds = [b(0.1 + 0.2), b(1e-300), b(12_345.678_901_234_5)];
        let text = file_text("m", "abc", &bounds);
        let back = read(&text, "abc").expect("valid").expect("same key");
        assert_eq!(back, bounds);
        assert!(read(&text, "abd").expect("valid").is_none());
    }

    #[test]
    fn a_broken_file_is_an_error_naming_the_field() {
        let text = file_text("m", "k", &[b(1.0), b(2.0), b(3.0)]);
        let bad = text.replace("\"certified\": 2.0", "\"certified\": -2.0");
        let e = read(&bad, "k").expect_err("negative");
        assert!(e.to_string().contains("l2.certified"), "{e}");
        let below = text.replace("\"certified\": 3.0", "\"certified\": 1.0");
        let e = read(&below, "k").expect_err("below the sample");
        assert!(e.to_string().contains("not a bound"), "{e}");
        assert!(read("{", "k").is_err());
    }
}
