//! Merge: shard folders joined into outputs byte-identical to one unsharded run.

use super::*;

/// Joins the outputs of shard runs (each folder with results.csv and summary.json) into `out`:
/// results.csv, pareto.csv, the plots and summary.json as one unsharded run writes them. The
/// shards must come from the same study and together cover its variants exactly once.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<StudyReport> {
    merge_into(dirs, out, false)
}

/// [`merge`]; `force`: write into a non-empty `out` (never into one of the shard folders, nor
/// over an interrupted sweep: [`merge_with`]).
pub fn merge_into(dirs: &[PathBuf], out: &Path, force: bool) -> Result<StudyReport> {
    merge_with(dirs, out, force, false)
}

/// [`merge_into`]; `discard_unfinished`: with `force`, also replace an interrupted sweep in `out`
/// (its progress record and recorded batches), which `force` alone refuses.
pub fn merge_with(
    dirs: &[PathBuf],
    out: &Path,
    force: bool,
    discard_unfinished: bool,
) -> Result<StudyReport> {
    let t0 = Instant::now();
    if dirs.is_empty() {
        return Err(Error::Usage("merge needs at least one shard folder".into()));
    }
    check_merge_out(dirs, out, force, discard_unfinished)?;
    // Each shard folder locked while it is read, so that a run still writing there is noticed.
    let (_locks, mut parts) = read_shards(dirs)?;
    parts.sort_by_key(|p| p.0.range[0]);
    let (first, first_table, first_dir) = &parts[0];
    // The merge writes its tables as the first shard wrote them.
    let format = Format::of_files(first.files.keys().map(String::as_str)).unwrap_or_default();
    check_same_study(&parts)?;
    check_coverage(&parts, dirs.len())?;
    let objectives: Vec<Objective> = first
        .objectives
        .iter()
        .map(|o| Objective::parse(o))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e: Error| {
            Error::input(first_dir.join("summary.json"), format!("objectives: {e}"))
        })?;

    let mut summary = merged_summary(&parts);
    let header = first_table.header.clone();
    let rows = add_shards(&mut summary, parts);
    let _lock = crate::outdir::open(out)?;
    remove_old_outputs(out)?;
    let table = Table { header, rows };
    let text = finish_table(
        out,
        table,
        &objectives,
        &mut summary,
        Instant::now(),
        t0,
        format,
    )?;
    Ok(StudyReport { summary, text })
}

/// A shard as the merge reads it: its summary, its results table and its folder.
type ShardPart = (Summary, Table, PathBuf);

/// Refuses an `out` that is one of the shard folders, or a used one without `force` (or an
/// interrupted sweep there without `discard_unfinished`).
fn check_merge_out(
    dirs: &[PathBuf],
    out: &Path,
    force: bool,
    discard_unfinished: bool,
) -> Result<()> {
    if let Ok(o) = out.canonicalize() {
        for d in dirs {
            if d.canonicalize().is_ok_and(|c| c == o) {
                return Err(Error::Usage(format!(
                    "--out {} is one of the shard folders to merge: write the merge to a folder of its own",
                    out.display()
                )));
            }
        }
        let used = std::fs::read_dir(out)
            .map_err(|e| Error::output(out, e.to_string()))?
            .next()
            .is_some();
        if used && !force {
            return Err(Error::Usage(format!(
                "--out {} is not empty: merge into a new or empty folder, or add --force to replace its outputs",
                out.display()
            )));
        }
        if used {
            refuse_unfinished(out, discard_unfinished, "merge --force")?;
        }
    }
    Ok(())
}

/// The read locks of the shard folders, each with the folder it locks.
type ShardLocks = Vec<(PathBuf, Option<crate::outdir::Lock>)>;

/// Locks and reads every shard folder, in the order given; the locks are held while kept.
fn read_shards(dirs: &[PathBuf]) -> Result<(ShardLocks, Vec<ShardPart>)> {
    let mut locks = Vec::with_capacity(dirs.len());
    let mut parts: Vec<ShardPart> = Vec::with_capacity(dirs.len());
    for d in dirs {
        if !d.is_dir() {
            return Err(Error::input(d, "not a folder"));
        }
        // A folder given twice is locked once (the coverage check reports the overlap).
        let canon = d.canonicalize().unwrap_or_else(|_| d.clone());
        if !locks.iter().any(|(c, _)| *c == canon) {
            locks.push((canon, crate::outdir::Lock::for_reading(d)?));
        }
        let (s, table) = read_shard(d)?;
        parts.push((s, table, d.clone()));
    }
    Ok((locks, parts))
}

/// One finished shard folder's summary (checked against the files it recorded) and table.
fn read_shard(d: &Path) -> Result<(Summary, Table)> {
    // A finished shard whose final clean-up was cut short (an intact summary.json beside a
    // complete progress record) is finished: its run files are ignored, not removed.
    if d.join(PROGRESS).exists() && !cleanup_pending(d) {
        return Err(Error::input(
            d.join(PROGRESS),
            format!(
                "{} holds an unfinished run: finish it (sweep ... --resume) before merging",
                d.display()
            ),
        ));
    }
    let sp = d.join(SUMMARY);
    let text = crate::input::read_text(&sp, crate::input::MAX_RECORD_BYTES).map_err(|e| {
        Error::input(
            &sp,
            format!("cannot read (is {} a finished shard?): {e}", d.display()),
        )
    })?;
    let s: Summary = serde_json::from_str(&text)
        .map_err(|e| Error::input(&sp, format!("not a study summary: {e}")))?;
    if s.fingerprint.is_empty() {
        return Err(Error::input(
            &sp,
            "carries no study fingerprint (written by an older hevsweep): rerun the shard",
        ));
    }
    for f in recorded_outputs(d, &s.files) {
        let got = file_hash(&d.join(f))?;
        if s.files.get(f) != Some(&got) {
            return Err(Error::input(
                d.join(f),
                format!(
                    "is not the file that {} recorded (another run wrote it, or it was changed): rerun the shard with --force",
                    sp.display()
                ),
            ));
        }
    }
    let table = read_shard_table(d, &s)?;
    Ok((s, table))
}

/// Refuses shards (sorted by range) from another study than the first, or with other columns.
fn check_same_study(parts: &[ShardPart]) -> Result<()> {
    let (first, first_table, first_dir) = &parts[0];
    let same = |s: &Summary| {
        s.fingerprint == first.fingerprint
            && s.design == first.design
            && s.sampling == first.sampling
            && s.variants_total == first.variants_total
            && s.variants_in_design == first.variants_in_design
            && s.cycles == first.cycles
            && s.objectives == first.objectives
            && s.calibrate == first.calibrate
            && s.controller == first.controller
            && s.procedure == first.procedure
            && s.version == first.version
    };
    for (s, t, d) in &parts[1..] {
        if !same(s) {
            return Err(Error::input(
                d.join("summary.json"),
                format!(
                    "comes from a different study than {} (its fingerprint differs: design, sampling, variant count, cycles, objectives, calibration, controller {} against {}, procedure or version)",
                    first_dir.display(),
                    controller_text(&s.controller),
                    controller_text(&first.controller)
                ),
            ));
        }
        if t.header != first_table.header {
            return Err(Error::input(
                d.join("results.csv"),
                format!(
                    "its columns differ from {}",
                    first_dir.join("results.csv").display()
                ),
            ));
        }
    }
    Ok(())
}

/// Refuses shards (sorted by range) that leave a gap, overlap, or do not reach the total.
fn check_coverage(parts: &[ShardPart], given: usize) -> Result<()> {
    let mut at = 0usize;
    for (s, _, d) in parts {
        if s.range[0] != at {
            let msg = if s.range[0] > at {
                format!(
                    "no shard covers variants {at}..{} (shard folders given: {})",
                    s.range[0], given
                )
            } else {
                format!(
                    "its variants {}..{} overlap another shard's",
                    s.range[0], s.range[1]
                )
            };
            return Err(Error::input(d.join("summary.json"), msg));
        }
        at = s.range[1];
    }
    if at != parts[0].0.variants_total {
        return Err(Error::Usage(format!(
            "the shards cover variants 0..{at} of {}: shard(s) missing",
            parts[0].0.variants_total
        )));
    }
    Ok(())
}

/// The merged run's summary as the first shard describes the study, with every shard's
/// backends and adapters (counts and timings not yet added).
fn merged_summary(parts: &[ShardPart]) -> Summary {
    let first = &parts[0].0;
    let mut summary = Summary {
        design: first.design.clone(),
        design_file: first.design_file.clone(),
        sampling: first.sampling.clone(),
        shard: Shard::default().to_string(),
        variants_total: first.variants_total,
        variants_in_design: first.variants_in_design,
        range: [0, first.variants_total],
        cycles: first.cycles.clone(),
        objectives: first.objectives.clone(),
        calibrate: first.calibrate,
        controller: first.controller.clone(),
        procedure: first.procedure.clone(),
        version: first.version.clone(),
        fingerprint: first.fingerprint.clone(),
        swept: first.swept.clone(),
        result_constraints: first.result_constraints.clone(),
        merged_from: parts.iter().map(|p| p.2.display().to_string()).collect(),
        ..Summary::default()
    };
    let uniq = |f: &dyn Fn(&Summary) -> &String| {
        let mut v: Vec<String> = Vec::new();
        for p in parts {
            let x = f(&p.0);
            if !x.is_empty() && !v.contains(x) {
                v.push(x.clone());
            }
        }
        v.join(", ")
    };
    summary.backend = uniq(&|s| &s.backend);
    summary.adapter = uniq(&|s| &s.adapter);
    summary
}

/// Adds every shard's counts and timings to `summary` and returns their rows, in shard order.
fn add_shards(summary: &mut Summary, parts: Vec<ShardPart>) -> Vec<csv::StringRecord> {
    let mut rows = Vec::new();
    let mut runs = 0.0;
    for (s, t, _) in parts {
        summary.counts.enumerated += s.counts.enumerated;
        summary.counts.dropped_by_constraint += s.counts.dropped_by_constraint;
        for (k, v) in &s.counts.dropped {
            *summary.counts.dropped.entry(k.clone()).or_default() += v;
        }
        summary.timings.enumerate_s += s.timings.enumerate_s;
        summary.timings.simulate_s += s.timings.simulate_s;
        runs += s.timings.variant_cycles_per_s * s.timings.simulate_s;
        rows.extend(t.rows);
    }
    if summary.timings.simulate_s > 0.0 {
        summary.timings.variant_cycles_per_s = runs / summary.timings.simulate_s;
    }
    rows
}

/// Removes the summary, the outputs and any run files a previous run left in `out`.
fn remove_old_outputs(out: &Path) -> Result<()> {
    for f in [&SUMMARY]
        .into_iter()
        .chain(OUTPUTS.iter())
        .chain([&PARTIAL, &PROGRESS])
    {
        let path = out.join(f);
        if path.exists() {
            std::fs::remove_file(&path).map_err(io_err(&path))?;
        }
    }
    Ok(())
}

/// A controller as a message names it: "ecms", "dp (51 SoC points)".
fn controller_text(c: &ControllerInfo) -> String {
    match c.soc_points {
        Some(n) => format!("{} ({n} SoC points)", c.kind),
        None if c.kind.is_empty() => "unrecorded".into(),
        None => c.kind.clone(),
    }
}

/// A shard's results table: its results.csv, or its results.parquet when it wrote only that.
fn read_shard_table(dir: &Path, s: &Summary) -> Result<Table> {
    match Format::of_files(s.files.keys().map(String::as_str)) {
        Some(Format::Parquet) => Table::read_parquet(&dir.join("results.parquet")),
        Some(_) => Table::read(&dir.join("results.csv")),
        None => Err(Error::input(
            dir.join(SUMMARY),
            "records neither results.csv nor results.parquet: rerun the shard",
        )),
    }
}
