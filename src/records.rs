//! records: part of the run stage (after train/eval, before report) — the run folder's two
//! tables, `episodes.csv` and `evaluations.csv`, one row per [`EpisodeRecord`] /
//! [`EvaluationRecord`], written and read through serde with the csv crate, so each record
//! struct is its file's one schema (columns in field order, named as the fields). Numbers are
//! written as serde/csv writes them: integers plainly, floats in their shortest round-trip form
//! (`ryu`: `0.1`, `1e-7`, `NaN`, `inf`), booleans as `true` / `false`.

use std::io;
use std::marker::PhantomData;
use std::path::Path;

use csv::{DeserializeErrorKind, StringRecord, Trim};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::train::{EpisodeRecord, EvaluationRecord};

/// Columns of `episodes.csv` (the fields of [`EpisodeRecord`], in order).
pub const EPISODES_HEADER: &str = "episode,reward,steps,success,average_reward,average_steps,total_steps,q0,epsilon,mean_loss,wall_seconds";
/// Columns of `evaluations.csv` (the fields of [`EvaluationRecord`], in order).
pub const EVALUATIONS_HEADER: &str =
    "episode,total_steps,statistic,mean_reward,success_rate,mean_steps";

/// A record type with a table of its own in a run folder.
pub trait Record: Serialize + DeserializeOwned {
    /// The file's name in a run folder.
    const FILE: &'static str;
    /// The header line: the struct's field names, in order.
    const HEADER: &'static str;
    /// Boolean columns, which files written before the switch to serde hold as `0` / `1`.
    const FLAGS: &'static [&'static str] = &[];
}

impl Record for EpisodeRecord {
    const FILE: &'static str = "episodes.csv";
    const HEADER: &'static str = EPISODES_HEADER;
    const FLAGS: &'static [&'static str] = &["success"];
}

impl Record for EvaluationRecord {
    const FILE: &'static str = "evaluations.csv";
    const HEADER: &'static str = EVALUATIONS_HEADER;
}

/// Why a table could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot read {path}")]
    Read {
        path: String,
        #[source]
        source: io::Error,
    },

    #[error("{path} line 1: header {found:?} is not the expected {expected:?}")]
    Header {
        path: String,
        found: String,
        expected: &'static str,
    },

    #[error("{path} line {line}: {detail}")]
    Row {
        path: String,
        line: u64,
        detail: String,
    },

    #[error("cannot write a row of {file}: {detail}")]
    Write { file: &'static str, detail: String },
}

/// Rows of `R` appended to `W` (a file, or a `Vec<u8>` held in memory), after its header line.
/// Each row is handed to `W` as it is appended.
pub struct RecordWriter<R: Record, W: io::Write = Vec<u8>> {
    csv: csv::Writer<W>,
    rows: PhantomData<R>,
}

impl<R: Record, W: io::Write> RecordWriter<R, W> {
    /// A writer onto `out` that has written the header line.
    pub fn new(out: W) -> Result<Self, RecordError> {
        let mut csv = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(out);
        csv.write_record(R::HEADER.split(','))
            .and_then(|()| Ok(csv.flush()?))
            .map_err(|e| write_error::<R>(&e))?;
        Ok(RecordWriter {
            csv,
            rows: PhantomData,
        })
    }

    /// Appends `row`.
    pub fn append(&mut self, row: &R) -> Result<(), RecordError> {
        self.csv
            .serialize(row)
            .and_then(|()| Ok(self.csv.flush()?))
            .map_err(|e| write_error::<R>(&e))
    }

    /// The underlying writer.
    pub fn into_inner(self) -> Result<W, RecordError> {
        self.csv.into_inner().map_err(|e| RecordError::Write {
            file: R::FILE,
            detail: e.error().to_string(),
        })
    }
}

impl<R: Record> RecordWriter<R, Vec<u8>> {
    /// A table held in memory, holding its header line.
    pub fn in_memory() -> Self {
        Self::new(Vec::new()).expect("writing to memory cannot fail")
    }

    /// The whole file so far: the header and every row appended.
    pub fn bytes(&self) -> &[u8] {
        self.csv.get_ref()
    }
}

fn write_error<R: Record>(e: &csv::Error) -> RecordError {
    RecordError::Write {
        file: R::FILE,
        detail: e.to_string(),
    }
}

/// Reads every row of the table at `path`, whose first line must be `R::HEADER`. Errors name
/// the file, the line and the bad value.
pub fn read<R: Record>(path: &Path) -> Result<Vec<R>, RecordError> {
    let shown = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| RecordError::Read {
        path: shown.clone(),
        source,
    })?;
    read_from(file, &shown)
}

/// Reads the rows of `R` from `input`; `shown` names it in errors.
/// Deserializes an f64 written by serde_json, where a NaN becomes `null`: `null` reads as NaN
/// (for `#[serde(deserialize_with = "f64_or_nan")]` on the figures of `summary.json`).
pub fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

pub fn read_from<R: Record>(input: impl io::Read, shown: &str) -> Result<Vec<R>, RecordError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(Trim::All)
        .from_reader(input);
    let row_error = |line: u64, detail: String| RecordError::Row {
        path: shown.to_string(),
        line,
        detail,
    };
    let read_error = |e: csv::Error| match e.kind() {
        csv::ErrorKind::Utf8 { pos, .. } => row_error(
            pos.as_ref().map_or(0, |p| p.line()),
            "is not UTF-8 text".into(),
        ),
        _ => match e.into_kind() {
            csv::ErrorKind::Io(source) => RecordError::Read {
                path: shown.to_string(),
                source,
            },
            other => row_error(0, format!("{other:?}")),
        },
    };
    let columns: Vec<&str> = R::HEADER.split(',').collect();
    let mut records = reader.records();
    let header = match records.next() {
        Some(record) => record.map_err(read_error)?,
        None => StringRecord::new(),
    };
    if header.iter().ne(columns.iter().copied()) {
        return Err(RecordError::Header {
            path: shown.to_string(),
            found: joined(&header),
            expected: R::HEADER,
        });
    }
    let flags: Vec<usize> = R::FLAGS
        .iter()
        .filter_map(|f| columns.iter().position(|c| c == f))
        .collect();
    let mut rows = Vec::new();
    for record in records {
        let record = record.map_err(read_error)?;
        let line = record.position().map_or(0, |p| p.line());
        if record.len() != columns.len() {
            return Err(row_error(
                line,
                format!(
                    "{} fields in {:?}, expected {} ({})",
                    record.len(),
                    joined(&record),
                    columns.len(),
                    R::HEADER
                ),
            ));
        }
        let record = legacy_flags(record, &flags);
        let row = record.deserialize::<R>(Some(&header)).map_err(|e| {
            let field = match e.kind() {
                csv::ErrorKind::Deserialize { err, .. } => err.field().map(|f| (f, err.kind())),
                _ => None,
            };
            let detail = match field {
                Some((f, kind)) => {
                    let (column, value) = (columns[f as usize], &record[f as usize]);
                    let expected = match kind {
                        DeserializeErrorKind::ParseFloat(_) => "a number",
                        DeserializeErrorKind::ParseInt(_) => "a whole number ≥ 0",
                        DeserializeErrorKind::ParseBool(_) => "true or false",
                        _ => "a value of the column's type",
                    };
                    format!("{column} = {value:?} is not {expected}")
                }
                None => format!("{:?}: {e}", joined(&record)),
            };
            row_error(line, detail)
        })?;
        rows.push(row);
    }
    Ok(rows)
}

/// The fields of `record` joined by commas, as its line reads (less padding).
fn joined(record: &StringRecord) -> String {
    record.iter().collect::<Vec<_>>().join(",")
}

/// `record` with `0` / `1` in the boolean columns `flags` read as `false` / `true`.
fn legacy_flags(record: StringRecord, flags: &[usize]) -> StringRecord {
    if !flags.iter().any(|&i| matches!(&record[i], "0" | "1")) {
        return record;
    }
    let mut out: StringRecord = record
        .iter()
        .enumerate()
        .map(|(i, field)| match field {
            "0" if flags.contains(&i) => "false",
            "1" if flags.contains(&i) => "true",
            other => other,
        })
        .collect();
    out.set_position(record.position().cloned());
    out
}

/// Every row of an `episodes.csv`.
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeRecord>, RecordError> {
    read(path)
}

/// Every row of an `evaluations.csv`.
pub fn read_evaluations(path: &Path) -> Result<Vec<EvaluationRecord>, RecordError> {
    read(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn episode(k: u64) -> EpisodeRecord {
        EpisodeRecord {
            episode: k,
            reward: -12.010000000000002,
            steps: 7,
            success: k.is_multiple_of(2),
            average_reward: 0.1 + 0.2,
            average_steps: 7.5,
            total_steps: 100 * k,
            q0: 0.213_826_91,
            epsilon: 0.985_108_244_208_37,
            mean_loss: f32::NAN,
            wall_seconds: 1.5e-5,
        }
    }

    fn evaluation() -> EvaluationRecord {
        EvaluationRecord {
            episode: 25,
            total_steps: 750,
            statistic: -102.06643999999969,
            mean_reward: f64::NEG_INFINITY,
            success_rate: 0.007,
            mean_steps: 29.854,
        }
    }

    /// Serde's own header (the field names) is the constant the files are checked against.
    fn serde_header<R: Record>(row: &R) -> String {
        let mut csv = csv::Writer::from_writer(Vec::new());
        csv.serialize(row).unwrap();
        let bytes = csv.into_inner().unwrap();
        String::from_utf8(bytes)
            .unwrap()
            .lines()
            .next()
            .unwrap()
            .into()
    }

    #[test]
    fn headers_are_the_field_names() {
        assert_eq!(serde_header(&episode(1)), EPISODES_HEADER);
        assert_eq!(serde_header(&evaluation()), EVALUATIONS_HEADER);
    }

    #[test]
    fn rows_round_trip_and_read_as_written() {
        let mut table = RecordWriter::<EpisodeRecord>::in_memory();
        assert_eq!(table.bytes(), format!("{EPISODES_HEADER}\n").as_bytes());
        table.append(&episode(1)).unwrap();
        table.append(&episode(2)).unwrap();
        let text = String::from_utf8(table.bytes().to_vec()).unwrap();
        // Written by hand from the values above, as ryu prints them (shortest round trip).
        assert_eq!(
            text.lines().nth(1).unwrap(),
            "1,-12.010000000000002,7,false,0.30000000000000004,7.5,100,0.21382691,\
             0.98510824420837,NaN,0.000015"
        );
        let back: Vec<EpisodeRecord> = read_from(text.as_bytes(), "episodes.csv").unwrap();
        assert_eq!(back.len(), 2);
        assert!(back[0].mean_loss.is_nan() && back[1].success);
        let same = |a: &EpisodeRecord, b: &EpisodeRecord| {
            EpisodeRecord {
                mean_loss: 0.0,
                ..a.clone()
            } == EpisodeRecord {
                mean_loss: 0.0,
                ..b.clone()
            }
        };
        assert!(same(&back[0], &episode(1)) && same(&back[1], &episode(2)));

        let mut evals = RecordWriter::<EvaluationRecord>::in_memory();
        evals.append(&evaluation()).unwrap();
        let text = evals.bytes().to_vec();
        assert!(String::from_utf8_lossy(&text).contains(",-inf,"));
        let back: Vec<EvaluationRecord> = read_from(&text[..], "evaluations.csv").unwrap();
        assert_eq!(back, [evaluation()]);
    }

    #[test]
    fn a_writer_appends_to_a_file() {
        let path =
            std::env::temp_dir().join(format!("pickplace-records-{}.csv", std::process::id()));
        {
            let file = std::fs::File::create(&path).unwrap();
            let mut w = RecordWriter::<EvaluationRecord, _>::new(file).unwrap();
            w.append(&evaluation()).unwrap();
            // The row is in the file before the writer is dropped.
            assert_eq!(read_evaluations(&path).unwrap(), [evaluation()]);
            w.append(&evaluation()).unwrap();
            w.into_inner().unwrap().sync_all().unwrap();
        }
        assert_eq!(
            read_evaluations(&path).unwrap(),
            [evaluation(), evaluation()]
        );
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn files_of_the_old_writer_still_read() {
        // Lines as the positional writer before serde wrote them: success as 0/1, wall time to
        // six decimals, padding spaces tolerated.
        let text = format!(
            "{EPISODES_HEADER}\n1,-114.2,30,0,-114.2,30,30,0.21382691,0.985,NaN,0.000017\n\
             2, -12, 9, 1, -63.1, 19.5, 39, 1.5, 0.97, 0.25, 0.000040\n"
        );
        let rows: Vec<EpisodeRecord> = read_from(text.as_bytes(), "episodes.csv").unwrap();
        assert_eq!((rows[0].success, rows[1].success), (false, true));
        assert_eq!((rows[1].steps, rows[1].wall_seconds), (9, 0.00004));
    }

    #[test]
    fn errors_name_the_file_line_and_value() {
        let err = |text: &str| {
            read_from::<EpisodeRecord>(text.as_bytes(), "run/episodes.csv")
                .unwrap_err()
                .to_string()
        };
        let e = err("episode,reward\n1,2\n");
        assert!(
            e.contains("run/episodes.csv line 1") && e.contains("\"episode,reward\""),
            "{e}"
        );
        assert!(err("").contains("line 1: header \"\""));
        let good = "1,2,3,false,1,1,3,0.5,0.9,NaN,0.1";
        let e = err(&format!(
            "{EPISODES_HEADER}\n{good}\n2,x,3,false,1,1,3,0.5,0.9,NaN,0.1\n"
        ));
        assert!(e.contains("line 3: reward = \"x\" is not a number"), "{e}");
        let e = err(&format!(
            "{EPISODES_HEADER}\n1,2,-3,true,1,1,3,0.5,0.9,NaN,0.1\n"
        ));
        assert!(
            e.contains("line 2: steps = \"-3\" is not a whole number"),
            "{e}"
        );
        let e = err(&format!(
            "{EPISODES_HEADER}\n1,2,3,yes,1,1,3,0.5,0.9,NaN,0.1\n"
        ));
        assert!(e.contains("success = \"yes\" is not true or false"), "{e}");
        let e = err(&format!("{EPISODES_HEADER}\n1,2,3\n"));
        assert!(
            e.contains("line 2: 3 fields in \"1,2,3\", expected 11"),
            "{e}"
        );
        let e = read_episodes(Path::new("/nonexistent/episodes.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot read /nonexistent/episodes.csv"), "{e}");
    }

    proptest! {
        /// Any record, NaN and infinities included, reads back as it was written (NaN as NaN).
        #[test]
        fn any_evaluation_round_trips(
            episode in any::<u64>(),
            total_steps in any::<u64>(),
            values in proptest::array::uniform4(any::<f64>()),
        ) {
            let row = EvaluationRecord {
                episode,
                total_steps,
                statistic: values[0],
                mean_reward: values[1],
                success_rate: values[2],
                mean_steps: values[3],
            };
            let mut table = RecordWriter::<EvaluationRecord>::in_memory();
            table.append(&row).unwrap();
            let back: Vec<EvaluationRecord> =
                read_from(table.bytes(), "evaluations.csv").unwrap();
            let bits = |r: &EvaluationRecord| {
                [r.statistic, r.mean_reward, r.success_rate, r.mean_steps]
                    .map(|v| if v.is_nan() { u64::MAX } else { v.to_bits() })
            };
            prop_assert_eq!(back.len(), 1);
            prop_assert_eq!((back[0].episode, back[0].total_steps), (episode, total_steps));
            prop_assert_eq!(bits(&back[0]), bits(&row));
        }
    }
}
