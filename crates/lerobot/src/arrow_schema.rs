//! The `ARROW:schema` parquet metadata value, encoded without the Arrow crates.
//!
//! Parquet has no fixed-size list: pyarrow stores `fixed_size_list<float32>[n]` as a plain LIST and
//! keeps the exact Arrow type in the file's key-value metadata under `ARROW:schema`, as a base64
//! Arrow IPC message holding a `Schema` flatbuffer. Without it pyarrow (and so `datasets` and
//! LeRobot) would read the vectors as variable-length `list<float>`. Only the three column types a
//! LeRobot episode file uses are encoded. Table layouts and union/enum values are those of Arrow's
//! `format/Schema.fbs` and `format/Message.fbs` (metadata version V5).

use flatbuffers::{FlatBufferBuilder, TableFinishedWIPOffset, WIPOffset};

/// The Arrow type of one top-level column.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum ArrowColumn {
    /// `fixed_size_list<item: float>[n]`.
    FixedSizeListF32(usize),
    /// `float` (float32).
    Float32,
    /// `int64`.
    Int64,
}

/// `Type` union discriminants in Schema.fbs.
const TYPE_INT: u8 = 2;
const TYPE_FLOATING_POINT: u8 = 3;
const TYPE_FIXED_SIZE_LIST: u8 = 16;
/// `Precision.SINGLE` (FloatingPoint's precision is a short enum: HALF, SINGLE, DOUBLE).
const PRECISION_SINGLE: i16 = 1;
/// `MetadataVersion.V5`, what Arrow >= 1.0 writes.
const METADATA_V5: i16 = 4;
/// `MessageHeader.Schema`.
const HEADER_SCHEMA: u8 = 1;

/// The vtable slot of a table's field number `id` (flatbuffers: 4 + 2 * id).
const fn slot(id: u16) -> u16 {
    4 + 2 * id
}

type Table = WIPOffset<TableFinishedWIPOffset>;

/// `FloatingPoint { precision: SINGLE }`.
fn float32_type(fbb: &mut FlatBufferBuilder) -> Table {
    let t = fbb.start_table();
    fbb.push_slot::<i16>(slot(0), PRECISION_SINGLE, 0);
    fbb.end_table(t)
}

/// An Arrow `Field` table: always nullable (as pyarrow writes LeRobot columns) and always with a
/// `children` vector, empty for primitives, since Arrow C++ rejects a field without one.
fn field(fbb: &mut FlatBufferBuilder, name: &str, type_type: u8, type_table: Table, children: &[Table]) -> Table {
    let name = fbb.create_string(name);
    let children = fbb.create_vector(children);
    let t = fbb.start_table();
    fbb.push_slot_always(slot(0), name);
    fbb.push_slot::<bool>(slot(1), true, false);
    fbb.push_slot::<u8>(slot(2), type_type, 0);
    fbb.push_slot_always(slot(3), type_table);
    fbb.push_slot_always(slot(5), children);
    fbb.end_table(t)
}

/// The base64 `ARROW:schema` value for `columns` (name, type) in order, with `metadata` as the
/// schema's custom key-value metadata (pyarrow repeats the file's `huggingface` entry there).
pub(crate) fn encode_arrow_schema(columns: &[(&str, ArrowColumn)], metadata: &[(&str, &str)]) -> String {
    let mut fbb = FlatBufferBuilder::new();
    let mut fields = Vec::with_capacity(columns.len());
    for &(name, column) in columns {
        let field = match column {
            ArrowColumn::Float32 => {
                let ty = float32_type(&mut fbb);
                field(&mut fbb, name, TYPE_FLOATING_POINT, ty, &[])
            }
            ArrowColumn::Int64 => {
                let t = fbb.start_table();
                fbb.push_slot::<i32>(slot(0), 64, 0); // bitWidth
                fbb.push_slot::<bool>(slot(1), true, false); // is_signed
                let ty = fbb.end_table(t);
                field(&mut fbb, name, TYPE_INT, ty, &[])
            }
            ArrowColumn::FixedSizeListF32(n) => {
                // pyarrow names the child of a fixed-size list `item`.
                let item_type = float32_type(&mut fbb);
                let item = field(&mut fbb, "item", TYPE_FLOATING_POINT, item_type, &[]);
                let t = fbb.start_table();
                // listSize is an int32 in Schema.fbs; a LeRobot vector is far shorter.
                fbb.push_slot::<i32>(slot(0), i32::try_from(n).unwrap_or(i32::MAX), 0);
                let ty = fbb.end_table(t);
                field(&mut fbb, name, TYPE_FIXED_SIZE_LIST, ty, &[item])
            }
        };
        fields.push(field);
    }
    let pairs: Vec<Table> = metadata
        .iter()
        .map(|&(key, value)| {
            let key = fbb.create_string(key);
            let value = fbb.create_string(value);
            let t = fbb.start_table();
            fbb.push_slot_always(slot(0), key);
            fbb.push_slot_always(slot(1), value);
            fbb.end_table(t)
        })
        .collect();
    let fields = fbb.create_vector(&fields);
    let pairs = fbb.create_vector(&pairs);
    // Schema { endianness: Little (the default, so omitted), fields, custom_metadata }.
    let t = fbb.start_table();
    fbb.push_slot_always(slot(1), fields);
    fbb.push_slot_always(slot(2), pairs);
    let schema = fbb.end_table(t);
    // Message { version, header_type, header, bodyLength: 0 (the default) }.
    let t = fbb.start_table();
    fbb.push_slot::<i16>(slot(0), METADATA_V5, 0);
    fbb.push_slot::<u8>(slot(1), HEADER_SCHEMA, 0);
    fbb.push_slot_always(slot(2), schema);
    let message = fbb.end_table(t);
    fbb.finish_minimal(message);
    let body = fbb.finished_data();
    // IPC encapsulation: continuation marker 0xFFFFFFFF, the little-endian int32 length of the
    // flatbuffer padded to 8 bytes, the flatbuffer, the padding (a schema message has no body).
    let padded = body.len().div_ceil(8) * 8;
    let mut ipc = Vec::with_capacity(8 + padded);
    ipc.extend_from_slice(&[0xFF; 4]);
    ipc.extend_from_slice(&u32::try_from(padded).unwrap_or(u32::MAX).to_le_bytes());
    ipc.extend_from_slice(body);
    ipc.resize(8 + padded, 0);
    base64::encode(ipc)
}
