//! `smpc models`: the built-in models with their dims and named tasks.

/// `smpc models`.
pub fn main() {
    println!(
        "{:<20} {:>3} {:>3} {:>4} {:>3} {:>7}  description",
        "model", "nx", "nu", "npos", "N", "delta"
    );
    for m in crate::models::MODELS {
        println!(
            "{:<20} {:>3} {:>3} {:>4} {:>3} {:>7}  {}",
            m.name,
            m.nx,
            m.nu,
            m.npos,
            m.horizon,
            m.sample_period,
            m.description.split(':').next().unwrap_or_default()
        );
        for t in m.tasks {
            let what = if !t.reference.is_empty() {
                let rows = t.reference.lines().filter(|l| !l.trim().is_empty()).count();
                let header = t.reference.lines().find(|l| !l.trim().is_empty());
                format!(
                    "reference {} with {} rows",
                    header.unwrap_or_default(),
                    rows.saturating_sub(1)
                )
            } else if t.goal.is_empty() {
                format!("target {:?}", t.target)
            } else {
                let g: Vec<String> = t.goal.iter().map(|(n, v)| format!("{n}={v}")).collect();
                format!("goal {}", g.join(","))
            };
            let from = if t.start.is_empty() {
                String::new()
            } else {
                let s: Vec<String> = t.start.iter().map(|(n, v)| format!("{n}={v}")).collect();
                format!(", from {}", s.join(","))
            };
            println!(
                "{:<20} task {} ({what}{from}, {} s): {}",
                "", t.name, t.duration, t.description
            );
        }
    }
}
