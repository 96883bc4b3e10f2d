//! A scene's views as the trainer takes them: image, mask, and for training
//! views the aligned priors (depth as inverse depth, 0 where the prior is
//! invalid; normals as stored), checked to be the image's size.

use urbangs_engine::image::ImageF32;
use urbangs_engine::train::trainer::TrainView;

use crate::priors::{Priors, PriorsError};
use crate::scene::{Scene, SceneError, Split};

#[derive(Debug, thiserror::Error)]
pub enum TrainViewsError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Priors(#[from] PriorsError),
    #[error(
        "the {what} prior of view '{view}' is {}x{}, the image {}x{}; rerun align-priors on this scene",
        prior.0, prior.1, image.0, image.1
    )]
    PriorSize {
        what: &'static str,
        view: String,
        prior: (usize, usize),
        image: (usize, usize),
    },
}

/// Mask pixels at or above this are kept.
const MASK_KEEP: f32 = 0.5;

/// The views of `split`, restricted to `names` when given; priors are
/// attached to training views only (a test view is scored on its image).
pub fn load_train_views(
    scene: &Scene,
    priors: Option<&Priors>,
    split: Split,
    names: Option<&[String]>,
) -> Result<Vec<TrainView>, TrainViewsError> {
    let mut out = Vec::new();
    for i in scene.split_indices(split) {
        let v = &scene.views()[i];
        if names.is_some_and(|n| !n.contains(&v.name)) {
            continue;
        }
        let image = scene.load_image(i)?;
        let mask = scene
            .load_mask(i)?
            .map(|m| m.data.iter().map(|&x| x >= MASK_KEEP).collect());
        let (mut prior_normal, mut prior_inv_depth) = (None, None);
        if split == Split::Train
            && let Some(pr) = priors
            && let Some(pv) = pr.load_view(&v.name)?
        {
            let check = |img: &ImageF32, what: &'static str| {
                if (img.width, img.height) == (image.width, image.height) {
                    Ok(())
                } else {
                    Err(TrainViewsError::PriorSize {
                        what,
                        view: v.name.clone(),
                        prior: (img.width, img.height),
                        image: (image.width, image.height),
                    })
                }
            };
            if let Some(d) = pv.depth {
                check(&d, "depth")?;
                let inv = d
                    .data
                    .iter()
                    .zip(&pv.depth_valid)
                    .map(|(&z, &ok)| if ok && z > 0.0 { 1.0 / z } else { 0.0 })
                    .collect();
                prior_inv_depth = Some(ImageF32::from_vec(d.width, d.height, 1, inv));
            }
            if let Some(n) = pv.normal {
                check(&n, "normal")?;
                prior_normal = Some(n);
            }
        }
        out.push(TrainView {
            name: v.name.clone(),
            camera: v.camera,
            image,
            mask,
            prior_normal,
            prior_inv_depth,
        });
    }
    Ok(out)
}
