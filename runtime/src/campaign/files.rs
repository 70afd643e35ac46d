//! A campaign's files, written all or nothing: staged aside and committed by rename, an
//! existing output refused unless it is the same campaign's.

use super::*;

pub(super) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CampaignError + '_ {
    move |source| CampaignError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn write_aside(path: &Path, text: &str) -> Result<(), CampaignError> {
    crate::output::write_aside(path, text).map_err(io(path))
}

/// The files of a campaign's output directory.
pub const FILES: [&str; 7] = [
    "campaign.csv",
    "campaign.json",
    "envelope.csv",
    "j_distribution.png",
    "j_distribution.svg",
    "error_envelope.png",
    "error_envelope.svg",
];

/// The journal of a campaign in progress, in its staging directory.
pub const JOURNAL: &str = "journal.jsonl";

/// Where the outputs for `out` are staged: the sibling `<out>.partial/`.
pub fn staging_dir(out: &Path) -> std::path::PathBuf {
    let mut name = out
        .file_name()
        .map(std::ffi::OsStr::to_os_string)
        .unwrap_or_else(|| "campaign".into());
    name.push(".partial");
    out.with_file_name(name)
}

/// Refuses an `out` that holds anything but a campaign's files (replacing it would lose
/// them).
///
/// # Errors
/// [`CampaignError::Mismatch`] naming the first foreign entry.
pub fn check_out(out: &Path) -> Result<(), CampaignError> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name();
        if !FILES.iter().any(|f| name == *f) {
            return Err(CampaignError::Mismatch(format!(
                "--out {} holds `{}`, which is not a campaign's file: give an empty directory or one a campaign wrote (it is replaced as a whole)",
                out.display(),
                name.to_string_lossy()
            )));
        }
    }
    Ok(())
}

/// Moves the staged set into `out` as one: the old set aside, the new one in, the old one
/// removed (a reader sees the old set or the new one, never a mix). `out` has passed
/// [`check_out`] ([`write`] checks it before staging anything).
fn commit(staging: &Path, out: &Path) -> Result<(), CampaignError> {
    let mut old = staging.as_os_str().to_os_string();
    old.push(".old");
    let old = std::path::PathBuf::from(old);
    if out.exists() {
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(out, &old).map_err(io(out))?;
    }
    std::fs::rename(staging, out).map_err(io(out))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old))?;
    }
    Ok(())
}

/// Writes `campaign.csv`, `envelope.csv`, `campaign.json` and the plots into `dir`: into
/// its staging directory first ([`staging_dir`]; a journal there is removed), then moved
/// into place as one set.
///
/// # Errors
/// [`CampaignError`] naming the file; `dir` is then as it was.
pub fn write(
    dir: &Path,
    rows: &mut [CampaignRow],
    envelope: &[Vec<f64>],
    order: &[String],
    spec: CampaignSpec,
    dt: f64,
) -> Result<Aggregate, CampaignError> {
    crate::plot::check_font()?;
    check_out(dir)?;
    let out = dir;
    let staging = staging_dir(out);
    std::fs::create_dir_all(&staging).map_err(io(&staging))?;
    let dir = staging.as_path();
    let agg = aggregate(rows, order, spec);
    let mut csv = COLUMNS.join(",");
    csv.push('\n');
    for r in rows.iter() {
        let _ = write!(csv, "{},{}", r.seed, r.controller);
        for v in &r.values {
            let _ = write!(csv, ",{v}");
        }
        csv.push('\n');
    }
    write_aside(&dir.join("campaign.csv"), &csv)?;
    let mut env = String::from("t");
    for c in order {
        let _ = write!(env, ",{c}");
    }
    env.push('\n');
    let len = envelope.iter().map(Vec::len).max().unwrap_or(0);
    for k in 0..len {
        let _ = write!(env, "{}", k as f64 * dt);
        for e in envelope {
            let _ = write!(env, ",{}", e.get(k).copied().unwrap_or(f64::NAN));
        }
        env.push('\n');
    }
    write_aside(&dir.join("envelope.csv"), &env)?;
    write_aside(
        &dir.join("campaign.json"),
        &(serde_json::to_string_pretty(&agg)? + "\n"),
    )?;
    let costs: Vec<(String, Vec<f64>)> = order
        .iter()
        .map(|c| {
            (
                c.clone(),
                rows.iter()
                    .filter(|r| &r.controller == c)
                    .map(|r| r.value("total_cost"))
                    .collect(),
            )
        })
        .collect();
    crate::plot::write_cdf(
        dir,
        "j_distribution",
        "total cost J over the runs",
        "J",
        &costs,
    )?;
    let t: Vec<f64> = (0..len).map(|k| k as f64 * dt).collect();
    let series: Vec<(String, Vec<f64>)> = order
        .iter()
        .cloned()
        .zip(envelope.iter().cloned())
        .collect();
    crate::plot::write_lines(
        dir,
        "error_envelope",
        "worst position error over the runs",
        "max |p - p_ref| [m]",
        &t,
        &series,
    )?;
    let journal = dir.join(JOURNAL);
    if journal.exists() {
        std::fs::remove_file(&journal).map_err(io(&journal))?;
    }
    commit(dir, out)?;
    Ok(agg)
}
