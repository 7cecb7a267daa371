//! Scene catalogs in Parquet: a built catalog round-trips with the pinned schema, a truncated
//! file is an error that names it, and a file of another schema version or another table is
//! refused by name; catalogs and grasp files name the meshes of their run directory relatively, so the run can move.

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
        let batch = arrow_array::RecordBatch::try_new(schema, batch.columns().to_vec()).expect("batch");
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

#[test]
fn a_catalog_names_its_meshes_relative_to_its_folder_and_moves_with_it() {
    let root = tempfile::tempdir().expect("tempdir");
    let run = root.path().join("run");
    let cat =
        build_catalog(&ObjectSource::Builtin(2), &CatalogOptions::new(run.join("objects"))).expect("catalog");
    let path = run.join("scenes.parquet");
    write_catalog(&cat.scenes, &path).expect("write");
    // On disk: relative names.
    let file = std::fs::File::open(&path).expect("open");
    let batch = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .expect("parquet")
        .build()
        .expect("reader")
        .next()
        .expect("a batch")
        .expect("readable");
    let stored = hugs_schemas::scenes_from_batch(&batch).expect("rows");
    assert!(stored.iter().all(|s| s.mesh_path.starts_with("objects/")), "{:?}", stored[0].mesh_path);
    // The folder moves (another mount path): the meshes are found where it is now.
    let moved = root.path().join("elsewhere");
    std::fs::rename(&run, &moved).expect("move");
    let read = read_catalog(&moved.join("scenes.parquet")).expect("read");
    assert_eq!(read.len(), cat.scenes.len());
    for s in &read {
        assert!(s.mesh_path.starts_with(&moved.display().to_string()), "{}", s.mesh_path);
        assert!(std::path::Path::new(&s.mesh_path).is_file(), "{} missing", s.mesh_path);
    }
    // A mesh outside the folder keeps its absolute path.
    let outside = hugs_schemas::SceneRow { mesh_path: "/nonexistent/box.obj".into(), ..read[0].clone() };
    write_catalog(std::slice::from_ref(&outside), &moved.join("other.parquet")).expect("write");
    assert_eq!(
        read_catalog(&moved.join("other.parquet")).expect("read")[0].mesh_path,
        "/nonexistent/box.obj"
    );
}

#[test]
fn a_grasp_file_names_the_run_directory_s_meshes_relative_to_its_folder_and_moves_with_it() {
    use hugs_dataset::{GraspFileMeta, read_grasps, write_grasps};
    use hugs_schemas::{ContactMode, GraspRow, PriorMethod};
    let root = tempfile::tempdir().expect("tempdir");
    let run = root.path().join("run");
    let cat =
        build_catalog(&ObjectSource::Builtin(1), &CatalogOptions::new(run.join("objects"))).expect("catalog");
    let outside =
        hugs_schemas::SceneRow { mesh_path: "/nonexistent/box.obj".into(), ..cat.scenes[1].clone() };
    let meta = GraspFileMeta { scenes: vec![cat.scenes[0].clone(), outside], ..Default::default() };
    let row = GraspRow::new(
        "r",
        "j",
        "w",
        &cat.scenes[0].scene_id,
        0,
        1,
        "shadow",
        ContactMode::SingleTwo,
        PriorMethod::HeurMulti,
    );
    std::fs::create_dir_all(run.join("grasps")).expect("grasps/");
    let path = run.join("grasps/part-j.parquet");
    write_grasps(&path, std::slice::from_ref(&row), &meta).expect("write");
    // On disk: the run's mesh relative to grasps/, the other as it was.
    let file = std::fs::File::open(&path).expect("open");
    let builder =
        parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).expect("parquet");
    let stored: Vec<hugs_schemas::SceneRow> =
        serde_json::from_str(&builder.schema().metadata()["hugs.scenes"]).expect("scenes json");
    let name = std::path::Path::new(&cat.scenes[0].mesh_path)
        .file_name()
        .expect("name")
        .to_string_lossy()
        .into_owned();
    assert_eq!(stored[0].mesh_path, format!("../objects/{name}"));
    assert_eq!(stored[1].mesh_path, "/nonexistent/box.obj");
    // The run moves: the mesh is found where it is now.
    let moved = root.path().join("elsewhere");
    std::fs::rename(&run, &moved).expect("move");
    let (rows, read) = read_grasps(&moved.join("grasps/part-j.parquet")).expect("read");
    assert_eq!(rows.len(), 1);
    assert_eq!(read.scenes[0].mesh_path, moved.join("objects").join(&name).display().to_string());
    assert!(std::path::Path::new(&read.scenes[0].mesh_path).is_file());
    assert_eq!(read.scenes[1].mesh_path, "/nonexistent/box.obj");
}
