//! Resuming and merging campaigns: the journal of finished runs, a shard's directory read
//! back and checked, and shards merged into one campaign.

use super::*;

/// One finished run in the journal.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct JournalEntry {
    /// Its row.
    pub row: CampaignRow,
    /// Its solves.
    pub solves: usize,
    /// Its failed solves by kind.
    pub failures: Vec<crate::sim::FailureCount>,
}

/// A campaign's journal: one JSON line per finished run after a first line with the spec
/// hash, appended and flushed as runs finish.
pub struct Journal {
    file: std::sync::Mutex<std::fs::File>,
    path: std::path::PathBuf,
}

impl Journal {
    /// Opens the journal of the campaign `spec` for `out`. With `resume`, the runs an
    /// earlier, killed campaign of the same spec journalled are returned (a last line cut
    /// by the kill is dropped); without, a journal left by a killed campaign is an error
    /// (it would be lost).
    ///
    /// # Errors
    /// [`CampaignError`]: the journal is of another campaign, damaged, or unwritable.
    pub fn open(
        out: &Path,
        spec: &CampaignSpec,
        resume: bool,
    ) -> Result<(Journal, Vec<JournalEntry>), CampaignError> {
        use std::io::Write as _;
        let staging = staging_dir(out);
        let path = staging.join(JOURNAL);
        let head = format!("{{\"spec_hash\":\"{}\"}}", spec.hash());
        let mut done = Vec::new();
        match std::fs::read_to_string(&path) {
            Ok(text) if resume => {
                let mut lines = text.split_inclusive('\n');
                if lines.next().map(str::trim_end) != Some(head.as_str()) {
                    return Err(CampaignError::Mismatch(format!(
                        "--resume: the journal {} is of another campaign (its first line is not {head}): delete it or run that campaign's settings",
                        path.display()
                    )));
                }
                let lines: Vec<&str> = lines.collect();
                for (i, line) in lines.iter().enumerate() {
                    match serde_json::from_str::<JournalEntry>(line) {
                        Ok(e) if line.ends_with('\n') => done.push(e),
                        // The kill cut the last line: that run is done again.
                        _ if i + 1 == lines.len() => {}
                        Ok(_) | Err(_) => {
                            return Err(CampaignError::Format {
                                path: path.display().to_string(),
                                line: i + 2,
                                message: "not a journal entry".to_owned(),
                            });
                        }
                    }
                }
            }
            Ok(_) => {
                return Err(CampaignError::Mismatch(format!(
                    "{} holds the journal of a campaign that did not finish: --resume continues it (or delete {})",
                    path.display(),
                    staging.display()
                )));
            }
            Err(_) => {}
        }
        std::fs::create_dir_all(&staging).map_err(io(&staging))?;
        // The journal again from what is kept (a cut last line dropped).
        let mut text = head + "\n";
        for e in &done {
            text.push_str(&serde_json::to_string(e)?);
            text.push('\n');
        }
        let mut file = std::fs::File::create(&path).map_err(io(&path))?;
        file.write_all(text.as_bytes()).map_err(io(&path))?;
        file.sync_data().map_err(io(&path))?;
        Ok((
            Journal {
                file: std::sync::Mutex::new(file),
                path,
            },
            done,
        ))
    }

    /// Appends one finished run (one write of one line).
    ///
    /// # Errors
    /// [`CampaignError::Io`].
    pub fn append(&self, entry: &JournalEntry) -> Result<(), CampaignError> {
        use std::io::Write as _;
        let mut line = serde_json::to_string(entry)?;
        line.push('\n');
        let mut f = self
            .file
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        f.write_all(line.as_bytes()).map_err(io(&self.path))
    }
}

/// A shard as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Shard {
    /// Its rows.
    pub rows: Vec<CampaignRow>,
    /// The controllers, in campaign order.
    pub order: Vec<String>,
    /// The worst-error envelope, one column per controller.
    pub envelope: Vec<Vec<f64>>,
    /// What it ran.
    pub spec: CampaignSpec,
    /// Sample period of the envelope \[s\].
    pub sample_period: f64,
}

/// Reads a shard: its `campaign.csv` rows, `envelope.csv` columns and `campaign.json` spec.
///
/// # Errors
/// [`CampaignError`] naming file and line.
pub fn read_shard(dir: &Path) -> Result<Shard, CampaignError> {
    let path = dir.join("campaign.csv");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let bad = |line: usize, message: String| CampaignError::Format {
        path: path.display().to_string(),
        line,
        message,
    };
    if !text.ends_with('\n') {
        return Err(bad(
            text.lines().count(),
            "the last line does not end: the file is truncated".to_owned(),
        ));
    }
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if header != COLUMNS.join(",") {
        return Err(bad(
            1,
            format!("header `{header}` is not the campaign header"),
        ));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != COLUMNS.len() {
            return Err(bad(
                i + 2,
                format!("{} cells, expected {}", cells.len(), COLUMNS.len()),
            ));
        }
        let seed = cells[0]
            .parse()
            .map_err(|_| bad(i + 2, format!("seed `{}` is not an integer", cells[0])))?;
        let mut values = [0.0; 18];
        for (j, v) in values.iter_mut().enumerate() {
            *v = cells[j + 2].parse().map_err(|_| {
                bad(
                    i + 2,
                    format!("{} = `{}` is not a number", COLUMNS[j + 2], cells[j + 2]),
                )
            })?;
        }
        rows.push(CampaignRow {
            seed,
            controller: cells[1].to_owned(),
            values,
            pos_err: Vec::new(),
        });
    }
    let path = dir.join("envelope.csv");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let bad = |line: usize, message: String| CampaignError::Format {
        path: path.display().to_string(),
        line,
        message,
    };
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .skip(1)
        .map(str::to_owned)
        .collect();
    let mut env = vec![Vec::new(); header.len()];
    let mut dt = 0.0;
    for (i, line) in lines.enumerate() {
        let cells: Vec<f64> = line
            .split(',')
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| bad(i + 2, format!("`{line}` is not a row of numbers")))?;
        if cells.len() != header.len() + 1 {
            return Err(bad(
                i + 2,
                format!("{} cells, expected {}", cells.len(), header.len() + 1),
            ));
        }
        if i == 1 {
            dt = cells[0];
        }
        for (e, v) in env.iter_mut().zip(&cells[1..]) {
            e.push(*v);
        }
    }
    let path = dir.join("campaign.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| CampaignError::Format {
        path: path.display().to_string(),
        line: e.line(),
        message: e.to_string(),
    })?;
    let spec: CampaignSpec =
        serde_json::from_value(v["spec"].clone()).map_err(|e| CampaignError::Format {
            path: path.display().to_string(),
            line: 0,
            message: format!("`spec`: {e}"),
        })?;
    if v["spec_hash"].as_str() != Some(spec.hash().as_str()) {
        return Err(CampaignError::Format {
            path: path.display().to_string(),
            line: 0,
            message: format!(
                "`spec_hash` {} is not the hash of its `spec` ({}): edited, or written by another smpc",
                v["spec_hash"],
                spec.hash()
            ),
        });
    }
    Ok(Shard {
        rows,
        order: header,
        envelope: env,
        spec,
        sample_period: dt,
    })
}

/// Merges shard directories into `out` (the same files as an unsharded campaign).
///
/// # Errors
/// [`CampaignError`] when a shard is unreadable or truncated, shards differ in what they
/// ran, a shard is missing or given twice, or a shard's rows are not exactly its seeds.
pub fn merge(dirs: &[&Path], out: &Path) -> Result<Aggregate, CampaignError> {
    let mut all = Vec::new();
    let mut indices: BTreeMap<u64, &Path> = BTreeMap::new();
    let mut count: Option<u64> = None;
    let mut order: Option<Vec<String>> = None;
    let mut spec: Option<CampaignSpec> = None;
    let mut envelope: Vec<Vec<f64>> = Vec::new();
    let mut dt = 0.0;
    for d in dirs {
        let Shard {
            rows,
            order: o,
            envelope: env,
            spec: mut s,
            sample_period: step,
        } = read_shard(d)?;
        let (i, n) = s
            .shard_index()
            .map_err(|e| CampaignError::Mismatch(format!("{}: campaign.json: {e}", d.display())))?;
        if count.is_some_and(|c| c != n) {
            return Err(CampaignError::Mismatch(format!(
                "{} is shard {i}/{n}, the first shard given is of {} shards",
                d.display(),
                count.unwrap_or(0)
            )));
        }
        count = Some(n);
        if let Some(first) = indices.insert(i, d) {
            return Err(CampaignError::Mismatch(format!(
                "shard {i}/{n} is given twice: {} and {}",
                first.display(),
                d.display()
            )));
        }
        // Exactly its seeds for each controller: a truncated or hand-cut file is refused.
        let seeds = shard_seeds(s.first_seed, s.runs, i, n);
        for c in &s.controllers {
            let got: Vec<u64> = rows
                .iter()
                .filter(|r| &r.controller == c)
                .map(|r| r.seed)
                .collect();
            let want: Vec<u64> = seeds.clone().collect();
            if got != want {
                let missing: Vec<u64> = want.iter().filter(|w| !got.contains(w)).copied().collect();
                return Err(CampaignError::Mismatch(format!(
                    "{}: shard {i}/{n} has {} runs of {c}, expected {} (seeds {}..{}){}",
                    d.display(),
                    got.len(),
                    want.len(),
                    seeds.start,
                    seeds.end,
                    match missing.first() {
                        Some(m) => format!("; seed {m} is missing ({} in all)", missing.len()),
                        None => String::from("; seeds out of order or outside the shard"),
                    }
                )));
            }
        }
        if rows.iter().any(|r| !s.controllers.contains(&r.controller)) {
            return Err(CampaignError::Mismatch(format!(
                "{}: campaign.csv has rows of a controller its spec does not name",
                d.display()
            )));
        }
        s.shard = None;
        match (&order, &spec) {
            (Some(o0), Some(s0)) => {
                if o0 != &o || s0 != &s {
                    return Err(CampaignError::Mismatch(format!(
                        "{} ran another campaign (controllers {o:?}, spec {s:?}) than the first shard ({o0:?}, {s0:?})",
                        d.display()
                    )));
                }
            }
            _ => {
                order = Some(o.clone());
                spec = Some(s);
                envelope = vec![Vec::new(); o.len()];
            }
        }
        if step > 0.0 {
            dt = step;
        }
        for (e, new) in envelope.iter_mut().zip(env) {
            if e.len() < new.len() {
                e.resize(new.len(), 0.0);
            }
            for (a, b) in e.iter_mut().zip(new) {
                *a = a.max(b);
            }
        }
        all.extend(rows);
    }
    let n = count.unwrap_or(0);
    let missing: Vec<String> = (1..=n)
        .filter(|i| !indices.contains_key(i))
        .map(|i| format!("{i}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(CampaignError::Mismatch(format!(
            "shard(s) {} missing: a merge needs all {n} shards",
            missing.join(", ")
        )));
    }
    let order = order.unwrap_or_default();
    let mut seen = std::collections::BTreeSet::new();
    for r in &all {
        if !seen.insert((r.controller.clone(), r.seed)) {
            return Err(CampaignError::Mismatch(format!(
                "seed {} of {} is in more than one shard",
                r.seed, r.controller
            )));
        }
    }
    write(
        out,
        &mut all,
        &envelope,
        &order,
        spec.unwrap_or_default(),
        dt,
    )
}
