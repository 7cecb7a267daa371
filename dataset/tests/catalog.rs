//! Scene catalogs in Parquet: a built catalog round-trips with the pinned schema, a truncated
//! file is an error that names it, and a file of another schema version or another table is
//! refused by name.

use hugs_dataset::{read_catalog, write_catalog};
use hugs_scene::{CatalogOptions, ObjectSource, build_catalog};

#[test]
fn catalog_parquet_round_trips_and_has_the_schema() {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = CatalogOptions::new(dir.path().join("objects"));
    let cat = build_catalog(&ObjectSource::Builtin(3), &opts).expect("catalog");
    let path = dir.path().join("scenes.parquet");
    write_catalog(&cat.scenes, &path).expect("write");
    let file = std::fs::File::open(&path).expect("open");
    let reader =
        parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).expect("parquet");
    let schema = reader.schema().clone();
    let want = hugs_schemas::scene_schema();
    assert_eq!(schema.fields(), want.fields());
    assert_eq!(read_catalog(&path).expect("read"), cat.scenes);
    // A truncated file is an error that names it, not a panic.
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("truncate");
    let err = read_catalog(&path).expect_err("truncated");
    assert!(err.to_string().contains("scenes.parquet"), "{err}");
}

#[test]
fn a_catalog_of_another_schema_version_or_another_table_is_refused_by_name() {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = CatalogOptions::new(dir.path().join("objects"));
    let cat = build_catalog(&ObjectSource::Builtin(1), &opts).expect("catalog");
    let write_with = |name: &str, key: &str, value: &str| {
        let batch = hugs_schemas::scenes_to_batch(&cat.scenes);
        let mut schema = (*batch.schema()).clone();
        schema.metadata.insert(key.to_string(), value.to_string());
        let schema = std::sync::Arc::new(schema);
        let path = dir.path().join(name);
        let mut w = parquet::arrow::ArrowWriter::try_new(
            std::fs::File::create(&path).expect("create"),
            schema.clone(),
            None,
        )
        .expect("writer");
        let batch = arrow::array::RecordBatch::try_new(schema, batch.columns().to_vec()).expect("batch");
        w.write(&batch).expect("write");
        w.close().expect("close");
        path
    };
    let err = read_catalog(&write_with("future.parquet", "hugs.schema_version", "99")).expect_err("v99");
    let text = err.to_string();
    assert!(text.contains("future.parquet") && text.contains("schema version 99"), "{text}");
    let err = read_catalog(&write_with("grasps.parquet", "hugs.table", "grasps")).expect_err("a grasp file");
    assert!(err.to_string().contains("not a scene catalog"), "{err}");
    // The versions this build reads are read.
    let ok = write_with("current.parquet", "hugs.schema_version", &hugs_schemas::SCHEMA_VERSION.to_string());
    assert_eq!(read_catalog(&ok).expect("current version"), cat.scenes);
}
