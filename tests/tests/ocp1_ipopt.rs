//! OCP 1 of the paper's reach task, solved by our SQP (its QPs by the Riccati solver, and by
//! Clarabel alone) and by CasADi + IPOPT (through the project's venv): the same optimal cost
//! to 1e-4 relative and the same first input to 1e-3; the two QP solvers' SQPs agree to
//! 1e-8 with no QP left to the backup.

use std::io::Write as _;
use std::process::{Command, Stdio};

use nalgebra::{SMatrix, SVector};
use smooth_mpc_codegen::generate::Paths;
use smooth_mpc_codegen::venv;
use smooth_mpc_control::ocp::{Ocp1Settings, Ocp1Solver, Ocp1Status};
use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};

smooth_mpc_generated::three_link_planar_qp_layout!(name = ReachOcp1, horizon = 30);

const N: usize = 30;

fn problem(s: &mut Ocp1Solver<Arm, ReachOcp1, 5, 3, 2>) {
    let d = &mut s.data;
    d.x_hat = SVector::from(arm::INITIAL_STATE);
    let target = SVector::<f64, 5>::new(2.0, 6.0, 0.0, 0.0, 0.0);
    for k in 0..=N {
        d.x_ref[k] = target;
        d.x_min[k] = SVector::from(arm::STATE_MIN);
        d.x_max[k] = SVector::from(arm::STATE_MAX);
    }
    for k in 0..N {
        d.u_min[k] = SVector::from(arm::INPUT_MIN);
        d.u_max[k] = SVector::from(arm::INPUT_MAX);
    }
    d.q = SVector::from(arm::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0)));
    d.r = SVector::from(arm::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0)));
    // Terminal weight and ellipsoid on the endpoint only (the joint angles are free).
    d.terminal_p = SMatrix::from_diagonal(&SVector::from([1.0, 1.0, 0.0, 0.0, 0.0]));
    d.terminal_factor = d.terminal_p;
    d.eps = 0.1;
    d.slack_weight = 100.0;
}

fn rows<const R: usize>(v: &[SVector<f64, R>]) -> Vec<Vec<f64>> {
    v.iter().map(|x| x.iter().copied().collect()).collect()
}

#[test]
fn sqp_matches_ipopt_on_the_reach_task() {
    let settings = Ocp1Settings {
        dt: arm::SAMPLE_PERIOD,
        substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
        ..Ocp1Settings::default()
    };
    let mut s = Ocp1Solver::<Arm, _, 5, 3, 2>::new(ReachOcp1::new(), settings).expect("layout");
    problem(&mut s);
    s.cold_start();
    let report = s.solve();
    eprintln!("SQP: {report:?}");
    assert_eq!(report.status, Ocp1Status::Converged, "{report:?}");
    assert_eq!(s.backup_solves(), 0, "a QP was left to Clarabel");
    let mut c = Ocp1Solver::<Arm, _, 5, 3, 2>::new(ReachOcp1::new(), settings).expect("layout");
    problem(&mut c);
    c.clarabel_only();
    c.cold_start();
    let on_clarabel = c.solve();
    eprintln!("SQP on Clarabel: {on_clarabel:?}");
    assert_eq!(on_clarabel.status, Ocp1Status::Converged);
    let rel = (report.cost - on_clarabel.cost).abs() / on_clarabel.cost;
    assert!(
        rel <= 1e-8,
        "Riccati {} vs Clarabel {} ({rel:e})",
        report.cost,
        on_clarabel.cost
    );

    let paths = Paths::workspace();
    let python = venv::ensure(&paths.root).expect("the pinned venv");
    let d = &s.data;
    let req = serde_json::json!({
        "model_py": paths.models.join("three_link_planar").join("model.py"),
        "params": { "L1": arm::Params::NOMINAL.l1, "L2": arm::Params::NOMINAL.l2, "L3": arm::Params::NOMINAL.l3 },
        "dt": settings.dt, "substeps": settings.substeps, "N": N,
        "x0": d.x_hat.iter().collect::<Vec<_>>(),
        "x_ref": rows(&d.x_ref), "x_min": rows(&d.x_min), "x_max": rows(&d.x_max),
        "u_min": rows(&d.u_min), "u_max": rows(&d.u_max),
        "q": d.q.iter().collect::<Vec<_>>(), "r": d.r.iter().collect::<Vec<_>>(),
        "P": (0..5).map(|i| (0..5).map(|j| d.terminal_p[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "L": (0..5).map(|i| (0..5).map(|j| d.terminal_factor[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "eps": d.eps, "slack_weight": d.slack_weight,
    });
    let script = paths
        .root
        .join("tests")
        .join("tests")
        .join("python")
        .join("ocp1_ipopt.py");
    let mut child = Command::new(python)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(req.to_string().as_bytes())
        .expect("write");
    let out = child.wait_with_output().expect("ipopt run");
    assert!(
        out.status.success(),
        "IPOPT script failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ipopt: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    eprintln!("IPOPT: {ipopt}");
    assert_eq!(ipopt["status"], "Solve_Succeeded");
    let j_ipopt = ipopt["cost"].as_f64().expect("cost");
    let rel = (report.cost - j_ipopt).abs() / j_ipopt.abs();
    assert!(
        rel <= 1e-4,
        "cost: SQP {} vs IPOPT {j_ipopt} (relative {rel:e})",
        report.cost
    );
    for j in 0..3 {
        let u = ipopt["u0"][j].as_f64().expect("u0");
        let diff = (s.inputs()[0][j] - u).abs();
        assert!(
            diff <= 1e-3,
            "u0[{j}]: SQP {} vs IPOPT {u}",
            s.inputs()[0][j]
        );
    }
}
