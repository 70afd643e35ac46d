//! OCP 2 with the model's named constraints against the same OCP 2 without them, on the
//! same data: the smooth controller's QPs along a run of the unicycle's `avoid` task (the
//! disc's rows active on the way past it) and of the cart-pole's `shuttle_soft` (two soft
//! rows per stage), each solved by the Riccati engine with the model's structure and with
//! that structure's constraint blocks (and rows) left out.
//!
//! `cargo bench -p smooth-mpc-runtime --bench constraints`

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use smooth_mpc_control::controller::Controller;
use smooth_mpc_control::engine::OcpEngine;
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::prelude::*;
use smooth_mpc_control::qp::Ocp2Data;
use smooth_mpc_runtime::models::cart_pole::Model as CartPole;
use smooth_mpc_runtime::models::unicycle::Model as Unicycle;

/// The OCP 2 data of every plan along a nominal smooth run of `task`.
fn planner_data<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    task: &str,
) -> Vec<Ocp2Data<NX, NU>> {
    let task = Task::<NX, NU, NPOS>::named::<M>(task).expect("declared");
    let mut c = SmoothController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        SmoothSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("smooth");
    let mut plant = Plant::<M, NX, NU, NPOS>::new(
        task.initial_state(),
        PlantSettings::for_model::<M, NX, NU, NPOS>(Disturbance::None, 0.0, 0),
    );
    let samples = (task.default_duration() / M::SAMPLE_PERIOD) as usize;
    let mut out = Vec::new();
    let mut last = None;
    for k in 0..samples {
        let a = c.step(k, k as f64 * M::SAMPLE_PERIOD, plant.state());
        if let Some(p) = c.planner() {
            let d = p.data();
            if last.as_ref() != Some(d) {
                out.push(d.clone());
                last = Some(d.clone());
            }
        }
        plant.step(&a.u, M::SAMPLE_PERIOD).expect("finite");
    }
    out
}

fn pair<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    c: &mut Criterion,
    name: &str,
    task: &str,
) {
    let with = planner_data::<M, NX, NU, NPOS>(task);
    let s = M::ocp_structure(M::N_HORIZON);
    let mut bare = s.clone();
    bare.linear.clear();
    let without: Vec<Ocp2Data<NX, NU>> = with
        .iter()
        .map(|d| Ocp2Data {
            linear: Vec::new(),
            ..d.clone()
        })
        .collect();
    let mut e_with = OcpEngine::<NX, NU>::new(&s).expect("engine");
    let mut e_without = OcpEngine::<NX, NU>::new(&bare).expect("engine");
    for (a, b) in with.iter().zip(&without) {
        assert!(
            e_with.solve(a).solved() && e_without.solve(b).solved(),
            "{name}"
        );
    }
    eprintln!(
        "{name}: {} QPs, {} constraint rows each (N = {})",
        with.len(),
        s.linear_rows(),
        s.n
    );
    let mut g = c.benchmark_group("ocp2_constraints");
    let mut i = 0;
    g.bench_function(BenchmarkId::new(name, "with"), |b| {
        b.iter(|| {
            i = (i + 1) % with.len();
            black_box(e_with.solve(black_box(&with[i])))
        })
    });
    let mut i = 0;
    g.bench_function(BenchmarkId::new(name, "without"), |b| {
        b.iter(|| {
            i = (i + 1) % without.len();
            black_box(e_without.solve(black_box(&without[i])))
        })
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    pair::<Unicycle, 3, 2, 2>(c, "unicycle_avoid", "avoid");
    pair::<CartPole, 4, 1, 2>(c, "cart_pole_shuttle_soft", "shuttle_soft");
}

criterion_group!(constraints, benches);
criterion_main!(constraints);
