//! The control crate's integration tests in one binary: each file is a module, so the
//! crate, the generated models and the controllers' generic code are compiled and linked
//! once for all of them rather than once per file. The tests that need a binary of their
//! own stay beside this folder: those that count allocations with a global allocator
//! (`loop_alloc`, `qp_alloc`, `realtime_alloc`), the macro-hygiene crate (`qp_hygiene`)
//! and the examples' runner (`examples`).

mod check;
mod closed_loop;
mod constraints;
mod dynamics;
mod linear_rows;
mod other_shapes;
mod plant;
mod qp_layout;
mod retarget;
mod riccati;
mod rk4;
mod rti;
mod settings;
mod task;
mod tube;
