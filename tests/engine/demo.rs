//! The README's first command, `rigtransfer demo`: the bundled example through the job
//! service (asset upload, job, events, downloads), checked against the CLI's transfer of
//! the same files.

use std::path::Path;

use crate::helpers::{largest_gap, read_rig, rigtransfer, transfer_from};

#[test]
fn the_demo_writes_the_rig_the_cli_writes_for_the_bundled_example() {
    let dir = tempfile::tempdir().unwrap();
    let (out, data) = (dir.path().join("demo-out"), dir.path().join("data"));
    let demo = rigtransfer(&[
        "demo".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--data-dir".as_ref(),
        data.as_os_str(),
    ]);
    let stdout = String::from_utf8_lossy(&demo.stdout);
    assert!(
        demo.status.success(),
        "demo failed: {stdout}{}",
        String::from_utf8_lossy(&demo.stderr)
    );
    assert!(stdout.contains("53 shapes, 9 influence objects, 1 clips"), "{stdout}");

    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/ict");
    let file = |name: &str| example.join(name);
    // The example's source landmarks are the shared set's, which `transfer_from` passes.
    let cli = transfer_from(
        &file("source_rig.glb"),
        &file("target.glb"),
        &file("target_landmarks.json"),
        "cli",
        dir.path(),
        None,
    );
    assert!(cli.status.success(), "{}", cli.stderr);
    let (cli_glb, cli_report) = (cli.output, cli.report);

    let (served, direct) = (read_rig(&out.join("result.glb")), read_rig(&cli_glb));
    let limits = rigtransfer::gltf_io::Limits::default();
    let target_bytes = std::fs::read(file("target.glb")).unwrap();
    let (target, _) = rigtransfer::gltf_io::read_target(&target_bytes, None, &limits).unwrap();
    assert_eq!(largest_gap(&served.skin.surface.positions, &target.positions), 0.0);
    assert_eq!(served.skin.shapes.len(), 53);
    assert_eq!(served.skin.shapes.len(), direct.skin.shapes.len());
    for (s, d) in served.skin.shapes.iter().zip(&direct.skin.shapes) {
        assert_eq!(s.name, d.name);
        let gap = largest_gap(&s.position_deltas, &d.position_deltas);
        assert!(gap <= 1e-7, "shape {}: the service's deltas differ by {gap}", s.name);
    }
    assert_eq!(served.skin.joints.len(), direct.skin.joints.len());
    assert_eq!(served.influences.len(), 9);
    for (s, d) in served.influences.iter().zip(&direct.influences) {
        let (s, d) = (&s.primitives[0].positions, &d.primitives[0].positions);
        assert!(largest_gap(s, d) <= 1e-7, "an influence object moved differently");
    }
    let names =
        |rig: &rigtransfer::rig::Rig| rig.clips.iter().map(|c| c.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&served), vec!["Talk".to_owned()]);

    let report = |path: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    };
    let (served, direct) = (report(&out.join("report.json")), report(&cli_report));
    assert_eq!(served["stick"], direct["stick"], "the stick's distances differ");
    assert_eq!(served["correspondence"], direct["correspondence"]);
}
