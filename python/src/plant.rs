//! The simulated plant of any model, as the Python class Plant.

use super::*;

// ---------------------------------------------------------------------------------------
// Plant

/// A simulated plant of any model.
trait PlantDyn: Send + Sync {
    fn state(&self) -> Vec<f64>;
    fn step(&mut self, u: &[f64]) -> Result<(), String>;
}

struct ErasedPlant<M, const NX: usize, const NU: usize, const NPOS: usize>(Plant<M, NX, NU, NPOS>);

impl<M, const NX: usize, const NU: usize, const NPOS: usize> PlantDyn
    for ErasedPlant<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    Plant<M, NX, NU, NPOS>: Send + Sync,
{
    fn state(&self) -> Vec<f64> {
        self.0.state().as_slice().to_vec()
    }

    fn step(&mut self, u: &[f64]) -> Result<(), String> {
        let u = SVector::<f64, NU>::from_column_slice(u);
        self.0
            .step(&u, M::SAMPLE_PERIOD)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
}

fn plant_model<
    M: DynamicsModel<NX, NU, NPOS> + Send + Sync + 'static,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
) -> Result<Box<dyn PlantDyn>, Fail>
where
    Plant<M, NX, NU, NPOS>: Send + Sync,
{
    let p = cli::prepare::<M, NX, NU, NPOS>(&a.c).map_err(|e| Fail::value(&e))?;
    Ok(Box::new(ErasedPlant(cli::sim_plant::<M, NX, NU, NPOS>(&p))))
}

/// The simulated plant of a built-in model (see the Python class `smooth_mpc.Plant`).
#[pyclass(module = "smooth_mpc._native", name = "Plant")]
pub(super) struct PyPlant {
    inner: Box<dyn PlantDyn>,
    info: &'static ModelInfo,
    u: Vec<f64>,
}

#[pymethods]
impl PyPlant {
    /// The plant of `smpc simulate ARGV…` (its task's initial state, disturbance, η and
    /// seed).
    #[new]
    #[pyo3(signature = (argv, reference_text=None))]
    pub(super) fn new(
        py: Python<'_>,
        argv: Vec<String>,
        reference_text: Option<String>,
    ) -> PyResult<Self> {
        let (inner, info) = py.detach(|| {
            let a = sim_args(&argv, reference_text)?;
            let info = info(&a.c.model)?;
            let inner = dispatch(
                &a.c.model,
                smooth_mpc_runtime::models::dispatch_model!(a.c.model.as_str(), plant_model, &a),
            )?;
            Ok::<_, Fail>((inner, info))
        })?;
        Ok(PyPlant {
            inner,
            info,
            u: vec![0.0; info.nu],
        })
    }

    /// The state now.
    #[getter]
    pub(super) fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.inner.state())
    }

    /// Applies `u` over one sample period with the plant's disturbance, as `smpc
    /// simulate` does; returns the new state.
    pub(super) fn step<'py>(
        &mut self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        read_vector(u, &mut self.u, "u", self.info.input_names)?;
        let (inner, us) = (&mut self.inner, &self.u);
        py.detach(|| inner.step(us))
            .map_err(PyRuntimeError::new_err)?;
        Ok(self.state(py))
    }

    /// The sample period δ \[s\].
    #[getter]
    pub(super) fn sample_period(&self) -> f64 {
        self.info.sample_period
    }
}
