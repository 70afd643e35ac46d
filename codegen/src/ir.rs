//! The checked-in intermediate between the two stages: CasADi instruction lists (JSON).
//!
//! Written by `codegen/python/export.py` to `generated/ir/<model>.json`; read here,
//! validated once, then evaluated (in `f64` or in interval arithmetic, see
//! [`crate::interval`]) and emitted as straight-line Rust ([`crate::emit`]).

use serde::Deserialize;
use serde_json::Value;

/// The IR file format version this crate reads.
pub const FORMAT: u32 = 1;

/// Why an IR file was rejected.
#[derive(Debug, thiserror::Error)]
pub enum IrError {
    /// Not JSON of the expected shape.
    #[error("malformed IR: {0}")]
    Json(#[from] serde_json::Error),
    /// Structurally invalid content.
    #[error("invalid IR: function `{function}`, instruction {index}: {message}")]
    Invalid {
        /// Function name.
        function: String,
        /// Instruction index (or `usize::MAX` for the function header).
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// A different format version.
    #[error(
        "IR format {found}, this codegen reads format {FORMAT}; regenerate with `cargo xtask codegen`"
    )]
    Format {
        /// The version found.
        found: u32,
    },
    /// A function the emitter needs is missing or has the wrong signature.
    #[error("IR lacks function `{0}` with the expected inputs and outputs")]
    MissingFunction(String),
}

/// An elementary operation of CasADi's SX virtual machine that we support.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum Op {
    Assign,
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    Sq,
    Twice,
    Sqrt,
    Inv,
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Exp,
    Log,
    Pow,
    Constpow,
    Fabs,
    Sinh,
    Cosh,
    Tanh,
    Fmin,
    Fmax,
}

impl Op {
    /// Whether the operation reads its second operand.
    pub fn is_binary(self) -> bool {
        use Op::*;
        matches!(self, Add | Sub | Mul | Div | Pow | Constpow | Fmin | Fmax)
    }

    /// The operation for CasADi's lower-case `OP_*` name, with its arity.
    pub fn from_name(name: &str) -> Option<(Op, usize)> {
        use Op::*;
        Some(match name {
            "assign" => (Assign, 1),
            "add" => (Add, 2),
            "sub" => (Sub, 2),
            "mul" => (Mul, 2),
            "div" => (Div, 2),
            "neg" => (Neg, 1),
            "sq" => (Sq, 1),
            "twice" => (Twice, 1),
            "sqrt" => (Sqrt, 1),
            "inv" => (Inv, 1),
            "sin" => (Sin, 1),
            "cos" => (Cos, 1),
            "tan" => (Tan, 1),
            "asin" => (Asin, 1),
            "acos" => (Acos, 1),
            "atan" => (Atan, 1),
            "exp" => (Exp, 1),
            "log" => (Log, 1),
            "pow" => (Pow, 2),
            "constpow" => (Constpow, 2),
            "fabs" => (Fabs, 1),
            "sinh" => (Sinh, 1),
            "cosh" => (Cosh, 1),
            "tanh" => (Tanh, 1),
            "fmin" => (Fmin, 2),
            "fmax" => (Fmax, 2),
            _ => return None,
        })
    }
}

/// One instruction; `w` indices address the function's work vector.
#[derive(Debug, Clone, PartialEq)]
pub enum Instr {
    /// `w <- inputs[arg][nz]`.
    Input {
        /// Destination.
        w: usize,
        /// Input argument index.
        arg: usize,
        /// Element of that argument.
        nz: usize,
    },
    /// `outputs[out].nonzeros[nz] <- w`.
    Output {
        /// Source.
        w: usize,
        /// Output index.
        out: usize,
        /// Nonzero index in the output's sparsity.
        nz: usize,
    },
    /// `w <- value`.
    Const {
        /// Destination.
        w: usize,
        /// The constant.
        value: f64,
    },
    /// `w <- op(args)`.
    Op {
        /// The operation.
        op: Op,
        /// Destination.
        w: usize,
        /// One or two sources.
        args: [usize; 2],
    },
}

/// Compressed-column sparsity of one output matrix.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct Sparsity {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Column pointers, length `cols + 1`.
    pub colind: Vec<usize>,
    /// Row index of each nonzero.
    pub row: Vec<usize>,
}

impl Sparsity {
    /// Number of structural nonzeros.
    pub fn nnz(&self) -> usize {
        self.row.len()
    }

    /// `(row, col)` of each nonzero, in storage order.
    pub fn entries(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::with_capacity(self.nnz());
        for c in 0..self.cols {
            for k in self.colind[c]..self.colind[c + 1] {
                out.push((self.row[k], c));
            }
        }
        out
    }
}

/// One CasADi function: named inputs, sparse outputs, straight-line instructions.
#[derive(Debug, Clone, PartialEq)]
pub struct Function {
    /// Name (`f`, `jac_x`, ...).
    pub name: String,
    /// Input argument names, each one of `x`, `u`, `p`.
    pub inputs: Vec<String>,
    /// Output sparsity patterns.
    pub outputs: Vec<Sparsity>,
    /// The instruction list.
    pub instructions: Vec<Instr>,
    /// Length of the work vector.
    pub work_len: usize,
}

/// A model's IR: the six functions that `export.py` writes.
#[derive(Debug, Clone, PartialEq)]
pub struct Ir {
    /// CasADi version that wrote it.
    pub casadi: String,
    /// Model name.
    pub model: String,
    /// The functions, in file order.
    pub functions: Vec<Function>,
    /// model.py's named constraints (`path_constraints`, `terminal_constraints`), in the
    /// order of the rows of the functions `path` and `terminal`.
    pub constraints: IrConstraints,
}

/// The named constraints the CasADi stage found.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IrConstraints {
    /// `path_constraints(x, u, p)`, one per row of `path`.
    #[serde(default)]
    pub path: Vec<ConstraintMeta>,
    /// `terminal_constraints(x, p)`, one per row of `terminal`.
    #[serde(default)]
    pub terminal: Vec<ConstraintMeta>,
}

/// One named constraint g ≤ 0 as the CasADi stage found it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstraintMeta {
    /// Its name.
    pub name: String,
    /// Its Jacobian in (x, u) is constant (it may still depend on the parameters).
    pub linear: bool,
    /// It reads u.
    pub input: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIr {
    format: u32,
    casadi: String,
    model: String,
    /// model.py's `limits(p)` when it defines one (read by [`model_limits`]).
    #[serde(default)]
    #[allow(dead_code)]
    limits: Option<crate::spec::ModelLimits>,
    #[serde(default)]
    constraints: IrConstraints,
    functions: Vec<RawFunction>,
}

/// The `limits` that the CasADi stage recorded (model.py's `limits(p)`), if any.
///
/// # Errors
/// Text that is not JSON, or limits that are not name → [lower, upper].
pub fn model_limits(text: &str) -> Result<Option<crate::spec::ModelLimits>, String> {
    #[derive(Deserialize)]
    struct Only {
        #[serde(default)]
        limits: Option<crate::spec::ModelLimits>,
    }
    serde_json::from_str::<Only>(text)
        .map(|o| o.limits)
        .map_err(|e| format!("its `limits`: {e}"))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFunction {
    name: String,
    inputs: Vec<String>,
    outputs: Vec<Sparsity>,
    instructions: Vec<Vec<Value>>,
}

impl Ir {
    /// Parses and validates IR text. `input_dims` gives the length of `x`, `u`, `p`.
    ///
    /// # Errors
    /// [`IrError`] naming the function and instruction.
    pub fn parse(text: &str, input_dims: &dyn Fn(&str) -> Option<usize>) -> Result<Ir, IrError> {
        let raw: RawIr = serde_json::from_str(text)?;
        if raw.format != FORMAT {
            return Err(IrError::Format { found: raw.format });
        }
        let functions = raw
            .functions
            .into_iter()
            .map(|f| Function::validate(f, input_dims))
            .collect::<Result<_, _>>()?;
        Ok(Ir {
            casadi: raw.casadi,
            model: raw.model,
            functions,
            constraints: raw.constraints,
        })
    }

    /// The function called `name` with `n_out` outputs.
    ///
    /// # Errors
    /// [`IrError::MissingFunction`].
    pub fn function(&self, name: &str, n_out: usize) -> Result<&Function, IrError> {
        self.functions
            .iter()
            .find(|f| f.name == name && f.outputs.len() == n_out)
            .ok_or_else(|| IrError::MissingFunction(name.to_owned()))
    }
}

impl Function {
    fn validate(
        raw: RawFunction,
        dims: &dyn Fn(&str) -> Option<usize>,
    ) -> Result<Function, IrError> {
        let name = raw.name.clone();
        let bad = |index: usize, message: String| IrError::Invalid {
            function: name.clone(),
            index,
            message,
        };
        let mut arg_dims = Vec::new();
        for a in &raw.inputs {
            arg_dims.push(dims(a).ok_or_else(|| bad(usize::MAX, format!("unknown input `{a}`")))?);
        }
        for (i, s) in raw.outputs.iter().enumerate() {
            let ok = s.colind.len() == s.cols + 1
                && s.colind.first() == Some(&0)
                && s.colind.windows(2).all(|w| w[0] <= w[1])
                && s.colind.last() == Some(&s.row.len())
                && s.row.iter().all(|&r| r < s.rows)
                && (0..s.cols).all(|c| {
                    s.row[s.colind[c]..s.colind[c + 1]]
                        .windows(2)
                        .all(|w| w[0] < w[1])
                });
            if !ok {
                return Err(bad(
                    usize::MAX,
                    format!("output {i} has an invalid CCS pattern"),
                ));
            }
        }
        let mut written: Vec<bool> = Vec::new();
        let mut outs_written: Vec<Vec<bool>> =
            raw.outputs.iter().map(|s| vec![false; s.nnz()]).collect();
        let mut instructions = Vec::with_capacity(raw.instructions.len());
        let idx = |v: &Value| v.as_u64().and_then(|x| usize::try_from(x).ok());
        for (k, ins) in raw.instructions.iter().enumerate() {
            let tag = ins
                .first()
                .and_then(Value::as_str)
                .ok_or_else(|| bad(k, "no operation name".into()))?;
            let nums: Vec<usize> = ins[1..].iter().filter_map(idx).collect();
            let read = |w: usize, written: &Vec<bool>| -> Result<(), IrError> {
                if written.get(w).copied().unwrap_or(false) {
                    Ok(())
                } else {
                    Err(bad(k, format!("reads work slot {w} before it is written")))
                }
            };
            let instr = match tag {
                "input" if nums.len() == 3 && ins.len() == 4 => {
                    let (w, arg, nz) = (nums[0], nums[1], nums[2]);
                    if arg >= arg_dims.len() || nz >= arg_dims[arg] {
                        return Err(bad(k, format!("input {arg}[{nz}] out of range")));
                    }
                    Instr::Input { w, arg, nz }
                }
                "output" if nums.len() == 3 && ins.len() == 4 => {
                    let (w, out, nz) = (nums[0], nums[1], nums[2]);
                    read(w, &written)?;
                    let slot = outs_written
                        .get_mut(out)
                        .and_then(|o| o.get_mut(nz))
                        .ok_or_else(|| bad(k, format!("output {out}[{nz}] out of range")))?;
                    *slot = true;
                    Instr::Output { w, out, nz }
                }
                "const" if ins.len() == 3 => {
                    let value = ins[2].as_f64().filter(|v| v.is_finite());
                    let value =
                        value.ok_or_else(|| bad(k, "constant is not a finite number".into()))?;
                    Instr::Const {
                        w: nums
                            .first()
                            .copied()
                            .ok_or_else(|| bad(k, "bad slot".into()))?,
                        value,
                    }
                }
                other => {
                    let (op, arity) = Op::from_name(other).ok_or_else(|| {
                        bad(k, format!("CasADi operation `{other}` is not supported by smooth-mpc's codegen"))
                    })?;
                    if nums.len() != 1 + arity || ins.len() != 2 + arity {
                        return Err(bad(k, format!("`{other}` takes {arity} argument(s)")));
                    }
                    for &a in &nums[1..] {
                        read(a, &written)?;
                    }
                    let args = [nums[1], *nums.get(2).unwrap_or(&nums[1])];
                    Instr::Op {
                        op,
                        w: nums[0],
                        args,
                    }
                }
            };
            if let Instr::Input { w, .. } | Instr::Const { w, .. } | Instr::Op { w, .. } = instr {
                if w >= written.len() {
                    written.resize(w + 1, false);
                }
                written[w] = true;
            }
            instructions.push(instr);
        }
        for (o, ws) in outs_written.iter().enumerate() {
            if let Some(nz) = ws.iter().position(|w| !w) {
                return Err(bad(
                    usize::MAX,
                    format!("output {o} nonzero {nz} is never written"),
                ));
            }
        }
        Ok(Function {
            name: raw.name,
            inputs: raw.inputs,
            outputs: raw.outputs,
            instructions,
            work_len: written.len(),
        })
    }

    /// Which elements of each input argument any output depends on (structurally).
    pub fn used_inputs(&self) -> Vec<(usize, usize)> {
        let mut used: Vec<(usize, usize)> = self
            .instructions
            .iter()
            .filter_map(|i| match i {
                Instr::Input { arg, nz, .. } => Some((*arg, *nz)),
                _ => None,
            })
            .collect();
        used.sort_unstable();
        used.dedup();
        used
    }

    /// The inputs that the operands of divisions, inverses, logarithms, square roots and
    /// powers depend on: where interval evaluation can become unbounded, so where a
    /// branch-and-bound must cut to make it finite (a mass-matrix determinant depends on
    /// the elbow angle alone).
    pub fn singular_inputs(&self) -> Vec<(usize, usize)> {
        let mut deps: Vec<Vec<(usize, usize)>> = vec![Vec::new(); self.work_len];
        let mut out: Vec<(usize, usize)> = Vec::new();
        for ins in &self.instructions {
            match *ins {
                Instr::Input { w, arg, nz } => deps[w] = vec![(arg, nz)],
                Instr::Const { w, .. } => deps[w].clear(),
                Instr::Output { .. } => {}
                Instr::Op {
                    op,
                    w,
                    args: [a, b],
                } => {
                    let singular = match op {
                        Op::Div => Some(b),
                        Op::Inv | Op::Log | Op::Sqrt | Op::Pow | Op::Constpow | Op::Tan => Some(a),
                        _ => None,
                    };
                    if let Some(s) = singular {
                        out.extend_from_slice(&deps[s]);
                    }
                    let mut d = deps[a].clone();
                    if op.is_binary() {
                        d.extend_from_slice(&deps[b]);
                    }
                    d.sort_unstable();
                    d.dedup();
                    deps[w] = d;
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The first operation whose value is not finite when the function is evaluated in
    /// `T` at `inputs`: (instruction index, operation, its operands).
    pub fn first_unbounded<T: Arith + Finite>(
        &self,
        inputs: &[&[T]],
    ) -> Option<(usize, Op, [T; 2])> {
        let mut work = vec![T::from_f64(0.0); self.work_len];
        for (i, ins) in self.instructions.iter().enumerate() {
            match *ins {
                Instr::Input { w, arg, nz } => work[w] = inputs[arg][nz],
                Instr::Const { w, value } => work[w] = T::from_f64(value),
                Instr::Output { .. } => {}
                Instr::Op {
                    op,
                    w,
                    args: [a, b],
                } => {
                    work[w] = T::apply(op, work[a], work[b]);
                    if !work[w].finite() {
                        return Some((i, op, [work[a], work[b]]));
                    }
                }
            }
        }
        None
    }

    /// Evaluates the function in any [`Arith`] type; `outputs[i]` gets the nonzeros of output `i`.
    pub fn eval<T: Arith>(&self, inputs: &[&[T]], work: &mut Vec<T>, outputs: &mut [Vec<T>]) {
        work.clear();
        work.resize(self.work_len, T::from_f64(0.0));
        for (o, s) in outputs.iter_mut().zip(&self.outputs) {
            o.clear();
            o.resize(s.nnz(), T::from_f64(0.0));
        }
        for ins in &self.instructions {
            match *ins {
                Instr::Input { w, arg, nz } => work[w] = inputs[arg][nz],
                Instr::Output { w, out, nz } => outputs[out][nz] = work[w],
                Instr::Const { w, value } => work[w] = T::from_f64(value),
                Instr::Op {
                    op,
                    w,
                    args: [a, b],
                } => work[w] = T::apply(op, work[a], work[b]),
            }
        }
    }
}

/// Whether a value is finite (both ends, for an interval).
pub trait Finite {
    /// Finite.
    fn finite(&self) -> bool;
}

/// Arithmetic the IR can be evaluated in: `f64`, or intervals for certified bounds.
pub trait Arith: Copy {
    /// A constant.
    fn from_f64(v: f64) -> Self;
    /// `op(a, b)`; unary operations ignore `b`.
    fn apply(op: Op, a: Self, b: Self) -> Self;
}

impl Arith for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }

    fn apply(op: Op, a: f64, b: f64) -> f64 {
        match op {
            Op::Assign => a,
            Op::Add => a + b,
            Op::Sub => a - b,
            Op::Mul => a * b,
            Op::Div => a / b,
            Op::Neg => -a,
            Op::Sq => a * a,
            Op::Twice => 2.0 * a,
            Op::Sqrt => a.sqrt(),
            Op::Inv => 1.0 / a,
            Op::Sin => a.sin(),
            Op::Cos => a.cos(),
            Op::Tan => a.tan(),
            Op::Asin => a.asin(),
            Op::Acos => a.acos(),
            Op::Atan => a.atan(),
            Op::Exp => a.exp(),
            Op::Log => a.ln(),
            Op::Pow | Op::Constpow => a.powf(b),
            Op::Fabs => a.abs(),
            Op::Sinh => a.sinh(),
            Op::Cosh => a.cosh(),
            Op::Tanh => a.tanh(),
            Op::Fmin => a.min(b),
            Op::Fmax => a.max(b),
        }
    }
}
