use super::*;

#[test]
fn a_row_survives_the_wire() {
    let s = FeedSample {
        seq: 9,
        t_ns: 12345,
        markers: vec![
            Some(Point3::new(1.0, 2.0, 3.0)),
            None,
            Some(Point3::new(-4.0, 5.0, 6.5)),
            None,
        ],
        tip: Some(Point3::new(7.0, 8.0, 9.0)),
        joints: RecordedJoints {
            translation_mm: Some(3.0),
            rotation_rad: None,
            insertion_mm: Some(40.0),
        },
    };
    let wire = s.to_wire(777).unwrap();
    assert_eq!(wire.acquired_ns, 777);
    assert_eq!(FeedSample::from_wire(&wire), s);
}

#[test]
fn seventeen_markers_do_not_fit_the_wire() {
    let s = FeedSample {
        seq: 1,
        t_ns: 0,
        markers: vec![None; 17],
        tip: None,
        joints: RecordedJoints::default(),
    };
    assert_eq!(s.to_wire(0).unwrap_err().markers, 17);
}
use proptest::prelude::*;

fn read(text: &str) -> Result<(FeedLayout, Vec<FeedSample>), FeedError> {
    read_feed(text.as_bytes(), "feed.csv")
}

fn err(text: &str) -> String {
    read(text).unwrap_err().to_string()
}

const HEADER3: &str = "seq,t_ns,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z,m3_x,m3_y,m3_z";

#[test]
fn reads_markers_missing_markers_tip_and_joints() {
    let text = format!(
        "{HEADER3},tip_x,tip_y,tip_z,insertion_mm\n\
         7,100,1,2,3,,,,-1.5,2,3e1,9,8,7,40\n\
         8,200,1,2,3,4,5,6,7,8,9,,,,\n"
    );
    let (layout, s) = read(&text).unwrap();
    assert_eq!(layout.marker_count(), 3);
    assert!(layout.tip && layout.insertion && !layout.translation && !layout.rotation);
    assert_eq!(s[0].seq, 7);
    assert_eq!(s[0].markers[1], None);
    assert_eq!(s[0].markers[2], Some(Point3::new(-1.5, 2.0, 30.0)));
    assert_eq!(s[0].tip, Some(Point3::new(9.0, 8.0, 7.0)));
    assert_eq!(s[0].joints.insertion_mm, Some(40.0));
    assert_eq!(s[1].tip, None);
    assert_eq!(s[1].joints.insertion_mm, None);
}

#[test]
fn columns_may_come_in_any_order() {
    let text = "m3_z,m3_y,m3_x,rotation_deg,t_ns,seq,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z\n\
                3,2,1,90,5,6,1,1,1,2,2,2\n";
    let (_, s) = read(text).unwrap();
    assert_eq!(s[0].markers[2], Some(Point3::new(1.0, 2.0, 3.0)));
    assert_eq!((s[0].seq, s[0].t_ns), (6, 5));
    assert!((s[0].joints.rotation_rad.unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
}

#[test]
fn bad_number_names_file_line_and_column() {
    let text = format!("{HEADER3}\n1,10,0,0,0,1,0,0,0,1,0\n2,20,0,0,0,1,O.5,0,0,1,0\n");
    assert_eq!(
        err(&text),
        "feed.csv:3: column `m2_y`: `O.5` is not a number"
    );
}

#[test]
fn half_empty_marker_names_the_empty_column() {
    let text = format!("{HEADER3}\n1,10,0,0,0,1,,0,0,1,0\n");
    assert_eq!(
        err(&text),
        "feed.csv:2: column `m2_y`: empty while other coordinates of `m2` are given; \
         leave all three empty for a point not seen"
    );
}

#[test]
fn short_row_is_an_error_with_its_line() {
    let text = format!("{HEADER3}\n1,10,0,0,0,1,0,0,0,1,0\n2,20,0,0\n");
    assert_eq!(err(&text), "feed.csv:3: row has 4 cells, the header has 11");
}

#[test]
fn blank_lines_do_not_shift_line_numbers() {
    let text = format!("\n{HEADER3}\n\n1,x,0,0,0,1,0,0,0,1,0\n");
    assert_eq!(
        err(&text),
        "feed.csv:4: column `t_ns`: `x` is not a whole number ≥ 0"
    );
}

#[test]
fn quoted_cell_is_not_a_number() {
    let text = format!("{HEADER3}\n1,10,\"0\",0,0,1,0,0,0,1,0\n");
    assert_eq!(
        err(&text),
        "feed.csv:2: column `m1_x`: `\"0\"` is not a number"
    );
}

#[test]
fn negative_sequence_number_is_refused() {
    let text = format!("{HEADER3}\n-1,10,0,0,0,1,0,0,0,1,0\n");
    assert!(err(&text).contains("column `seq`: `-1` is not a whole number"));
}

#[test]
fn header_problems_are_named() {
    assert_eq!(
        err("seq,t_ns,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z\n"),
        "feed.csv:1: 2 markers; a feed has between 3 and 8"
    );
    assert_eq!(
        err(&format!("{HEADER3},m5_x,m5_y,m5_z\n")),
        "feed.csv:1: marker columns must be m1…mN with _x, _y and _z each (m4 is missing while a higher-numbered marker is present)"
    );
    assert!(err(&format!("{HEADER3},speed\n")).contains("column `speed`: unknown column"));
    assert!(
        err(&format!("{HEADER3},tip_x,tip_y\n"))
            .contains("column `tip_z`: required column is missing")
    );
    assert!(
        err("t_ns,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z,m3_x,m3_y,m3_z\n")
            .contains("column `seq`: required column is missing")
    );
    assert!(err(&format!("{HEADER3},seq\n")).contains("column `seq`: column appears twice"));
    assert_eq!(
        err(""),
        "feed.csv:1: no header row (expected `seq,t_ns,m1_x,…`)"
    );
}

#[test]
fn nan_parses_so_the_pipeline_can_refuse_and_count_it() {
    let (_, s) = read(&format!("{HEADER3}\n1,10,NaN,0,0,1,0,0,0,1,inf\n")).unwrap();
    assert!(s[0].markers[0].unwrap().x.is_nan());
    assert!(s[0].markers[2].unwrap().z.is_infinite());
}

#[test]
fn writer_refuses_values_it_has_no_column_for() {
    let layout = FeedLayout::new(3).unwrap();
    let mut w = FeedWriter::new(Vec::new(), layout).unwrap();
    let mut s = FeedSample {
        seq: 4,
        t_ns: 0,
        markers: vec![None; 3],
        tip: Some(Point3::origin()),
        joints: RecordedJoints::default(),
    };
    assert_eq!(
        w.write(&s).unwrap_err().to_string(),
        "sample 4 has a `tip` value but the feed file has no such column"
    );
    s.tip = None;
    s.markers.push(None);
    assert!(matches!(
        w.write(&s),
        Err(FeedWriteError::MarkerCount { .. })
    ));
}

fn arb_point() -> impl Strategy<Value = Option<Point3<f64>>> {
    proptest::option::of(
        (-500.0..500.0f64, -500.0..500.0f64, -500.0..500.0f64)
            .prop_map(|(x, y, z)| Point3::new(x, y, z)),
    )
}

fn arb_sample(markers: usize) -> impl Strategy<Value = FeedSample> {
    (
        any::<u64>(),
        any::<u64>(),
        proptest::collection::vec(arb_point(), markers),
        arb_point(),
        proptest::option::of(-10.0..50.0f64),
        proptest::option::of(-3.0..3.0f64),
        proptest::option::of(0.0..100.0f64),
    )
        .prop_map(|(seq, t_ns, markers, tip, t, r, l)| FeedSample {
            seq,
            t_ns,
            markers,
            tip,
            joints: RecordedJoints {
                translation_mm: t,
                rotation_rad: r,
                insertion_mm: l,
            },
        })
}

fn write_all(layout: FeedLayout, samples: &[FeedSample]) -> Vec<u8> {
    let mut w = FeedWriter::new(Vec::new(), layout).unwrap();
    for s in samples {
        w.write(s).unwrap();
    }
    w.finish().unwrap()
}

proptest! {
    /// Write → read → write gives the same bytes, and what is read equals
    /// what was written to within the printed precision.
    #[test]
    fn written_feed_is_a_fixed_point(
        (count, samples) in (3usize..=8).prop_flat_map(|n| {
            proptest::collection::vec(arb_sample(n), 0..20).prop_map(move |s| (n, s))
        }),
    ) {
        let layout = FeedLayout::new(count).unwrap().with_tip().with_joints();
        let first = write_all(layout, &samples);
        let (read_layout, back) = read_feed(first.as_slice(), "mem").unwrap();
        prop_assert_eq!(read_layout, layout);
        prop_assert_eq!(back.len(), samples.len());
        for (a, b) in samples.iter().zip(&back) {
            prop_assert_eq!((a.seq, a.t_ns), (b.seq, b.t_ns));
            for (pa, pb) in a.markers.iter().zip(&b.markers) {
                prop_assert_eq!(pa.is_some(), pb.is_some());
                if let (Some(pa), Some(pb)) = (pa, pb) {
                    prop_assert!((pa - pb).norm() < 1e-6);
                }
            }
            prop_assert_eq!(a.joints.rotation_rad.is_some(), b.joints.rotation_rad.is_some());
        }
        let second = write_all(layout, &back);
        prop_assert_eq!(first, second);
    }
}
