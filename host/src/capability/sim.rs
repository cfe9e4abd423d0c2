//! The built-in simulator (`lightplanner-sim`) as a backend: the product's default world.

use super::backend::{Backend, BackendError, CameraInfo, Detection, Face, GripperState, Pose, Site, Vec3, Verdict};
use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use lightplanner_sim::{Scene, SimError, World};
use std::any::Any;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The simulated tabletop world behind perception, arm and evaluator.
pub struct SimBackend {
    /// The world; read its state after a run.
    pub world: World,
    /// How many protective stops the host issued.
    pub stops: Arc<AtomicUsize>,
    /// Motions take real time: this many seconds per second the simulated arm needs at its
    /// commanded speed (0: at once). From `LIGHTPLANNER_SIM_REALTIME`; a protective stop (the
    /// emergency stop) halts such a motion where the arm is.
    pub realtime: f64,
}

/// The environment variable giving [`SimBackend::realtime`].
pub const REALTIME_VAR: &str = "LIGHTPLANNER_SIM_REALTIME";

/// Read a scene file.
pub fn load_scene(location: &Location) -> Result<Scene, Diagnostic> {
    let text = location.read_text().map_err(|e| Diagnostic::file(location, format!("cannot read: {e}")))?;
    Scene::from_json_str(&text).map_err(|e| Diagnostic::file(location, e.to_string()))
}

impl SimBackend {
    /// A world built from `scene` under trial seed `seed` (0: exactly the file, no noise).
    pub fn new(scene: &Scene, seed: u64) -> Result<Self, SimError> {
        let realtime = std::env::var(REALTIME_VAR)
            .ok()
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|f| f.is_finite() && *f > 0.0)
            .unwrap_or(0.0);
        Ok(Self { world: World::new(scene, seed)?, stops: Arc::default(), realtime })
    }
}

impl SimBackend {
    /// Refused unless the scene has a mobile base.
    fn mobile(&self) -> Result<(), BackendError> {
        if self.world.is_mobile() {
            Ok(())
        } else {
            Err(BackendError::Refused(format!("scene '{}' has no mobile base (no sites)", self.world.scene_name())))
        }
    }
}

fn refused(err: SimError) -> BackendError {
    BackendError::Refused(err.to_string())
}

fn sim_pose(p: Pose) -> lightplanner_sim::Pose {
    lightplanner_sim::Pose { x: p.x, y: p.y, z: p.z, roll: p.roll, pitch: p.pitch, yaw: p.yaw }
}

fn grip(g: lightplanner_sim::GripState) -> GripperState {
    GripperState { closed: g.closed, holding: g.holding }
}

impl Backend for SimBackend {
    fn detect(&mut self, query: &str) -> Result<Vec<Detection>, BackendError> {
        Ok(self
            .world
            .detect(query)
            .into_iter()
            .map(|d| Detection { label: d.label, score: d.score, bbox: d.bbox })
            .collect())
    }

    fn pixel_to_point(&mut self, u: f64, v: f64) -> Result<Vec3, BackendError> {
        let [x, y, z] = self.world.pixel_to_point(u, v).map_err(refused)?;
        Ok(Vec3 { x, y, z })
    }

    fn depth_at(&mut self, u: f64, v: f64) -> Result<f64, BackendError> {
        self.world.depth_at(u, v).map_err(refused)
    }

    fn camera(&mut self) -> CameraInfo {
        let c = self.world.camera();
        CameraInfo { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy }
    }

    fn move_linear(&mut self, target: Pose, speed: f64) -> Result<(), BackendError> {
        let target = sim_pose(target);
        if self.realtime > 0.0 && speed > 0.0 {
            let from = self.world.pose();
            let metres =
                ((target.x - from.x).powi(2) + (target.y - from.y).powi(2) + (target.z - from.z).powi(2)).sqrt();
            let total = std::time::Duration::from_secs_f64(metres / speed * self.realtime);
            let ticks = (total.as_millis() / 10).max(1) as u32;
            let stops = self.stops.load(Ordering::SeqCst);
            for tick in 1..=ticks {
                std::thread::sleep(total / ticks);
                if self.stops.load(Ordering::SeqCst) != stops {
                    let f = f64::from(tick) / f64::from(ticks);
                    let at = |a: f64, b: f64| a + (b - a) * f;
                    let partway = lightplanner_sim::Pose {
                        x: at(from.x, target.x),
                        y: at(from.y, target.y),
                        z: at(from.z, target.z),
                        roll: at(from.roll, target.roll),
                        pitch: at(from.pitch, target.pitch),
                        yaw: at(from.yaw, target.yaw),
                    };
                    let _ = self.world.move_linear(partway, speed);
                    return Err(BackendError::Refused("a protective stop halted the motion partway".into()));
                }
            }
        }
        self.world.move_linear(target, speed).map_err(refused)
    }

    fn open_gripper(&mut self) -> Result<GripperState, BackendError> {
        self.world.gripper_open().map(grip).map_err(refused)
    }

    fn close_gripper(&mut self) -> Result<GripperState, BackendError> {
        self.world.gripper_close().map(grip).map_err(refused)
    }

    fn gripper(&mut self) -> Result<GripperState, BackendError> {
        Ok(grip(self.world.gripper()))
    }

    fn home(&mut self) -> Result<(), BackendError> {
        self.world.home().map_err(refused)
    }

    fn pose(&mut self) -> Result<Pose, BackendError> {
        let p = self.world.pose();
        Ok(Pose { x: p.x, y: p.y, z: p.z, roll: p.roll, pitch: p.pitch, yaw: p.yaw })
    }

    fn assess(&mut self, context: &str) -> Option<Verdict> {
        self.world.evaluate(context).map(|feedback| Verdict { success: false, feedback })
    }

    fn sites(&mut self) -> Result<Vec<Site>, BackendError> {
        self.mobile()?;
        Ok(self
            .world
            .sites()
            .into_iter()
            .map(|s| Site { name: s.name, room: s.room, description: s.description })
            .collect())
    }

    fn current_site(&mut self) -> Result<Option<String>, BackendError> {
        self.mobile()?;
        Ok(self.world.current_site())
    }

    fn navigate(&mut self, site: &str) -> Result<(), BackendError> {
        self.world.navigate(site).map_err(refused)
    }

    fn approach(&mut self, t: Vec3) -> Result<(), BackendError> {
        self.world.approach([t.x, t.y, t.z]).map_err(refused)
    }

    fn follow(&mut self, t: Vec3) -> Result<String, BackendError> {
        self.world.follow([t.x, t.y, t.z]).map_err(refused)
    }

    fn faces(&mut self) -> Result<Vec<Face>, BackendError> {
        Ok(self.world.faces().into_iter().map(|f| Face { id: f.id, score: f.score, bbox: f.bbox }).collect())
    }

    fn stopper(&self) -> Arc<dyn Fn() + Send + Sync> {
        let stops = self.stops.clone();
        Arc::new(move || {
            stops.fetch_add(1, Ordering::Relaxed);
        })
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

/// The detections a detection skill's result lists (`[{"label", "box", "score"}]`; items of
/// another shape are left out), for drawing them.
pub fn detections_in(result: &serde_json::Value) -> Vec<lightplanner_sim::Detection> {
    let item = |d: &serde_json::Value| {
        let label = d.get("label")?.as_str()?.to_string();
        let b = d.get("box")?.as_array().filter(|b| b.len() == 4)?;
        let mut bbox = [0.0; 4];
        for (slot, v) in bbox.iter_mut().zip(b) {
            *slot = v.as_f64()?;
        }
        let score = d.get("score").and_then(serde_json::Value::as_f64).unwrap_or(1.0);
        Some(lightplanner_sim::Detection { label, score, bbox })
    };
    result.as_array().into_iter().flatten().filter_map(item).collect()
}

/// The camera picture of the simulated world behind `backend` with `detections` drawn and
/// labelled (640x480 PNG); `None` when the backend is not the simulator.
pub fn render(backend: &mut dyn Backend, detections: &[lightplanner_sim::Detection]) -> Option<Vec<u8>> {
    backend.as_any_mut().downcast_mut::<SimBackend>().map(|s| s.world.render_png(detections))
}
