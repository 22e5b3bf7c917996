//! The parquet file of one episode: its schema and key-value metadata, laid out as pyarrow writes a
//! LeRobot episode, and the writer of its columns.
//!
//! An episode file has one `fixed_size_list<float32>[dim]` column per float32 feature, in spec
//! order, then `timestamp` (float32, s), `frame_index`, `episode_index`, `index` (global frame
//! number) and `task_index` (all int64), typed and annotated (the `huggingface` features JSON, the
//! `ARROW:schema` IPC schema) as pyarrow writes them for LeRobot.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::Path;
use std::sync::Arc;

use parquet::basic::{Compression, ConvertedType, LogicalType, Repetition, Type as PhysicalType};
use parquet::data_type::{DataType, FloatType, Int64Type};
use parquet::errors::ParquetError;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::{SerializedFileWriter, SerializedRowGroupWriter};
use parquet::schema::types::{Type, TypePtr};
use serde::Serialize;
use serde_json::{json, Value};

use crate::arrow_schema::{encode_arrow_schema, ArrowColumn};
use crate::error::{io_err, LerobotWriteError};
use crate::meta::Ordered;
use crate::spec::{DatasetSpec, FeatureKind, INDEX_COLUMNS};

/// The parquet layout of a dataset's episode files, the same for every episode.
#[derive(Debug)]
pub(crate) struct EpisodeSchema {
    /// The parquet schema of an episode file.
    schema: TypePtr,
    /// Its `ARROW:schema` and `huggingface` key-value metadata.
    key_value: Vec<KeyValue>,
}

impl EpisodeSchema {
    /// The layout of the episode files of a dataset of `spec`; `data` (the folder of the episode
    /// files) names errors.
    pub(crate) fn new(spec: &DatasetSpec, data: &Path) -> Result<Self, LerobotWriteError> {
        let (schema, key_value) = parquet_schema(spec, data)?;
        Ok(Self { schema, key_value })
    }

    /// Writes one episode's parquet file at `path`: one row group, columns in schema order (the
    /// spec's float32 features, each `frames x dim` values in `columns`, then `timestamps` and the
    /// four [`INDEX_COLUMNS`], one value per frame).
    pub(crate) fn write(
        &self,
        path: &Path,
        spec: &DatasetSpec,
        columns: &BTreeMap<String, Vec<f32>>,
        timestamps: &[f32],
        index_columns: &[Vec<i64>; 4],
    ) -> Result<(), LerobotWriteError> {
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).map_err(io_err(parent))?;
        }
        let file = wbwam_atomic::create_in_partial(path)?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata(Some(self.key_value.clone()))
            .build();
        let write = || -> Result<(), ParquetError> {
            let mut writer = SerializedFileWriter::new(&file, self.schema.clone(), Arc::new(props))?;
            let mut group = writer.next_row_group()?;
            for feature in &spec.features {
                if let FeatureKind::Float32 { dim } = feature.kind {
                    let values = &columns[&feature.key];
                    // Repetition level 0 starts a row's list, 1 continues it.
                    let rep: Vec<i16> = (0..values.len()).map(|k| i16::from(k % dim != 0)).collect();
                    write_column::<FloatType>(&mut group, values, Some(&rep))?;
                }
            }
            write_column::<FloatType>(&mut group, timestamps, None)?;
            for column in index_columns {
                write_column::<Int64Type>(&mut group, column, None)?;
            }
            group.close()?;
            writer.close()?;
            Ok(())
        };
        write().map_err(|source| LerobotWriteError::Parquet { path: path.to_path_buf(), source })?;
        // The folder is renamed into place whole; its files must be on disk before that rename.
        file.sync_all().map_err(io_err(path))
    }
}

/// Writes the next leaf column of `group`: every value present (definition level at its maximum,
/// LeRobot has no nulls), `rep` the repetition levels of a list column.
fn write_column<T: DataType>(
    group: &mut SerializedRowGroupWriter<'_, &File>,
    values: &[T::T],
    rep: Option<&[i16]>,
) -> Result<(), ParquetError> {
    let mut column =
        group.next_column()?.ok_or_else(|| ParquetError::General("more columns written than the schema has".into()))?;
    let writer = column.typed::<T>();
    let def = vec![writer.get_descriptor().max_def_level(); values.len()];
    writer.write_batch(values, Some(&def), rep)?;
    column.close()
}

/// The parquet schema of an episode file and its key-value metadata (`huggingface`, `ARROW:schema`),
/// laid out as pyarrow writes a LeRobot episode: every column optional, vectors as three-level
/// LISTs (`list` / `element`) that the Arrow schema declares `fixed_size_list<float32>`.
fn parquet_schema(spec: &DatasetSpec, data: &Path) -> Result<(TypePtr, Vec<KeyValue>), LerobotWriteError> {
    let pq = |source| LerobotWriteError::Parquet { path: data.to_path_buf(), source };
    let mut fields = Vec::new();
    let mut arrow = Vec::new();
    let mut hf = Vec::new();
    let leaf = |name: &str, physical| {
        Type::primitive_type_builder(name, physical).with_repetition(Repetition::OPTIONAL).build().map(Arc::new)
    };
    for f in &spec.features {
        if let FeatureKind::Float32 { dim } = f.kind {
            let list = Type::group_type_builder("list")
                .with_repetition(Repetition::REPEATED)
                .with_fields(vec![leaf("element", PhysicalType::FLOAT).map_err(pq)?])
                .build()
                .map_err(pq)?;
            let column = Type::group_type_builder(&f.key)
                .with_repetition(Repetition::OPTIONAL)
                .with_logical_type(Some(LogicalType::List))
                .with_converted_type(ConvertedType::LIST)
                .with_fields(vec![Arc::new(list)])
                .build()
                .map_err(pq)?;
            fields.push(Arc::new(column));
            arrow.push((f.key.as_str(), ArrowColumn::FixedSizeListF32(dim)));
            let value = json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": dim, "_type": "Sequence"});
            hf.push((f.key.clone(), value));
        }
    }
    for (name, physical, column, dtype) in
        std::iter::once(("timestamp", PhysicalType::FLOAT, ArrowColumn::Float32, "float32"))
            .chain(INDEX_COLUMNS.iter().map(|&n| (n, PhysicalType::INT64, ArrowColumn::Int64, "int64")))
    {
        fields.push(leaf(name, physical).map_err(pq)?);
        arrow.push((name, column));
        hf.push((name.to_owned(), json!({"dtype": dtype, "_type": "Value"})));
    }
    let schema = Type::group_type_builder("schema").with_fields(fields).build().map_err(pq)?;
    // `datasets` reads its feature types back from this entry (videos are not columns, so absent).
    let hf = serde_json::to_string(&HfMetadata { info: HfInfo { features: Ordered(hf) } })
        .map_err(|source| LerobotWriteError::Json { path: data.to_path_buf(), source })?;
    let arrow_schema = encode_arrow_schema(&arrow, &[("huggingface", &hf)]);
    let key_value = vec![KeyValue::new("ARROW:schema".into(), arrow_schema), KeyValue::new("huggingface".into(), hf)];
    Ok((Arc::new(schema), key_value))
}

/// The `huggingface` parquet metadata: the `datasets` feature types of the columns, in order.
#[derive(Serialize)]
struct HfMetadata {
    info: HfInfo,
}

/// `info` of [`HfMetadata`].
#[derive(Serialize)]
struct HfInfo {
    features: Ordered<Value>,
}
