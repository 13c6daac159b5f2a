//! Observations as images, recorders and dataset collection.

use dataset::{Dataset, DatasetWriter, Rollout, WriteMode};
use foldenv::collect::collect;
use foldenv::config::ObservationMode;
use foldenv::{
    ClothFoldEnv, EnvConfig, PolicyConfig, PolicyKind, Recorder, RolloutRecorder, VideoEvery,
    VideoRecorder, make_policy, run_episode,
};

fn small() -> EnvConfig {
    let mut c = EnvConfig::default();
    c.sim.cloth.spacing_m = 0.04;
    c.horizon = 12;
    c
}

#[test]
fn rgb_observations_follow_the_mode() {
    let mut env = ClothFoldEnv::new(small()).unwrap();
    let (obs, _) = env.reset(0).unwrap();
    assert_eq!(obs.rgb.as_ref().map(Vec::len), Some(64 * 64 * 3));
    let mut c = small();
    c.observation.mode = ObservationMode::Keypoints;
    let mut env = ClothFoldEnv::new(c).unwrap();
    assert!(env.reset(0).unwrap().0.rgb.is_none());
    let mut c = small();
    c.render.width = 32;
    c.render.height = 48;
    let mut env = ClothFoldEnv::new(c).unwrap();
    let (obs, _) = env.reset(0).unwrap();
    assert_eq!(obs.rgb.unwrap().len(), 32 * 48 * 3);
    assert_eq!(env.image_hw(), [48, 32]);
}

#[test]
fn the_rollout_recorder_makes_a_valid_dataset_rollout() {
    let mut env = ClothFoldEnv::new(small()).unwrap();
    let mut policy = make_policy(PolicyKind::Random, &PolicyConfig::default());
    let mut rec = RolloutRecorder::new();
    let summary = run_episode(&mut env, policy.as_mut(), 4, &mut rec).unwrap();
    let r: Rollout = rec.into_rollout();
    assert_eq!(r.layout_problem(), None);
    assert_eq!(r.len(), 12);
    assert_eq!(r.image_hw, [64, 64]);
    assert_eq!(r.keypoint_dim, 78);
    assert_eq!(
        r.terminals.iter().filter(|&&t| t).count(),
        1,
        "only the last step ends"
    );
    let total: f64 = r.rewards.iter().map(|&x| f64::from(x)).sum();
    assert!((total - summary.episode_return).abs() < 1e-4);
    // It round-trips through .npz bit for bit.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.npz");
    r.write_npz(&path).unwrap();
    assert_eq!(Rollout::read_npz(&path).unwrap(), r);
}

#[test]
fn particle_rollouts_hold_every_particle_and_the_grasps_of_the_episode() {
    let mut c = small();
    c.horizon = 20;
    c.observation.mode = ObservationMode::Particles;
    let mut env = ClothFoldEnv::new(c).unwrap();
    let (obs, _) = env.reset(1).unwrap();
    let n = env.sim().positions().len();
    assert!(obs.rgb.is_none(), "the particles mode renders nothing");
    assert!(env.observation_space().contains(&obs));
    assert_eq!(obs.particles.as_ref().map(foldenv::Particles::len), Some(n));

    let mut policy = make_policy(PolicyKind::PickDrag, &PolicyConfig::default());
    let mut rec = RolloutRecorder::new();
    let summary = run_episode(&mut env, policy.as_mut(), 1, &mut rec).unwrap();
    let r = rec.into_rollout();
    assert_eq!(r.layout_problem(), None);
    assert_eq!((r.num_particles, r.len(), r.has_images()), (n, 20, false));
    let last: Vec<f32> = env
        .sim()
        .positions()
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .collect();
    assert_eq!(r.particles_at(20), Some(&last[..]), "the final state");
    assert_eq!(
        r.particles_at(0),
        Some(&obs.particles.unwrap().positions[..])
    );
    let grasping = (0..20)
        .filter(|&t| r.held_at(t).unwrap().iter().any(|&h| h >= 0))
        .count();
    assert_eq!(grasping, summary.grasp_steps);
    assert!(grasping > 0, "pick-drag grasps within 20 steps");
    // A held particle moves with its picker: it is within reach of the picker's centre.
    let keypoints = r.keypoints_at(19).unwrap();
    assert_eq!(r.pickers_at(20), Some(&keypoints[keypoints.len() - 6..]));
    for (i, &h) in r.held_at(19).unwrap().iter().enumerate() {
        if h >= 0 {
            let p = &r.particles_at(20).unwrap()[3 * h as usize..3 * h as usize + 3];
            let picker = &r.pickers_at(20).unwrap()[3 * i..3 * i + 3];
            let gap: f32 = p.iter().zip(picker).map(|(a, b)| (a - b) * (a - b)).sum();
            assert!(
                gap.sqrt() < 0.06,
                "picker {i} holds particle {h} {} m away",
                gap.sqrt()
            );
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.npz");
    r.write_npz(&path).unwrap();
    assert_eq!(Rollout::read_npz(&path).unwrap(), r);
}

#[test]
fn an_optional_recorder_records_only_when_present() {
    let mut env = ClothFoldEnv::new(small()).unwrap();
    let mut policy = make_policy(PolicyKind::Random, &PolicyConfig::default());
    let mut alone = RolloutRecorder::new();
    run_episode(&mut env, policy.as_mut(), 4, &mut alone).unwrap();
    let mut present = Some(RolloutRecorder::new());
    run_episode(&mut env, policy.as_mut(), 4, &mut present).unwrap();
    assert_eq!(present.unwrap().into_rollout(), alone.into_rollout());
    let mut absent: Option<VideoRecorder> = None;
    assert!(!absent.wants_frames());
    run_episode(&mut env, policy.as_mut(), 4, &mut absent).unwrap();
    let video = Some(VideoRecorder::new(None, 16, VideoEvery::Frame, false));
    assert!(video.wants_frames());
}

#[test]
fn videos_take_a_frame_per_step_or_per_physics_frame() {
    let dir = tempfile::tempdir().unwrap();
    for (every, frames) in [(VideoEvery::Step, 13), (VideoEvery::Frame, 1 + 12 * 8)] {
        let path = dir.path().join("v.gif");
        let gif = render::GifWriter::create(&path, 32, 32, 8).unwrap();
        let mut rec = VideoRecorder::new(Some(gif), 32, every, true);
        let mut env = ClothFoldEnv::new(small()).unwrap();
        let mut policy = make_policy(PolicyKind::Scripted, &PolicyConfig::default());
        run_episode(&mut env, policy.as_mut(), 0, &mut rec).unwrap();
        assert!(rec.finish().unwrap().is_some());
        let mut decoder = gif::DecodeOptions::new()
            .read_info(std::fs::File::open(&path).unwrap())
            .unwrap();
        let mut n = 0;
        while decoder.read_next_frame().unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, frames, "{every:?}");
    }
}

fn collect_into(dir: &std::path::Path, threads: usize) -> Vec<Vec<u8>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let writer = DatasetWriter::create(dir, WriteMode::New).unwrap();
        collect(
            &small(),
            PolicyKind::Random,
            &PolicyConfig::default(),
            5,
            9,
            writer,
            &|| {},
        )
        .unwrap()
    });
    let data = Dataset::open(dir).unwrap();
    data.paths()
        .iter()
        .map(|p| std::fs::read(p).unwrap())
        .collect()
}

#[test]
fn collected_datasets_do_not_depend_on_the_thread_count() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let one = collect_into(a.path(), 1);
    assert_eq!(one.len(), 5);
    assert_eq!(one, collect_into(b.path(), 2));
    // The rollouts differ from each other (each has its own seed).
    assert_ne!(one[0], one[1]);
    // A second collection into the same directory is refused.
    let err = DatasetWriter::create(a.path(), WriteMode::New)
        .err()
        .unwrap();
    assert!(err.to_string().contains("--append"), "{err}");
}
