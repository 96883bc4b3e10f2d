# Real datasets with CityGaussian's per-scene settings (the paper's
# benchmarks: Mill-19, UrbanScene3D, GauU-Scene).
#
#   urbangs batch benchmarks/citygaussian.yaml --data-root /data --workspace /scratch/ws
#   urbangs batch benchmarks/citygaussian.yaml --data-root /data --only building --dry-run
#
# Datasets are laid out as CityGaussian prepares them (docs/pipeline.md,
# "Datasets"), relative to --data-root:
#   mill19/building-pixsfm, mill19/rubble-pixsfm          (kind mill19: train/ and val/)
#   urban_scene_3d/residence-pixsfm, .../sci-art-pixsfm   (kind urbanscene3d)
#   GauU_Scene/<scene>                                   (kind gauu: images, sparse/0, LiDAR .ply)
#
# Sources, and what could NOT be confirmed:
# * Mill-19 / UrbanScene3D: CityGaussian V1 block configs in the CityGaussian
#   repository's history: config/block_building_all_lr_c20_loss_10_lr2_r4.yaml,
#   block_rubble_all_lr_c9_loss_100_r4.yaml, block_residence_all_lr_c20_loss_8_r4.yaml,
#   block_sciart_all_lr_c9_loss_5_r4.yaml. They give block_dim (x, y, z) with one block on
#   the second axis ([4,1,5] building and residence, [3,1,3] rubble and sci-art), the
#   foreground aabb, the view-assignment threshold (their `opacity_threshold` with
#   filter_mode loss — the ε of B_vis: 0.1 building, 0.08 residence, 0.05 sci-art; the
#   rubble c9 config says 1.0, which turns the visibility rule off in effect) and
#   `resolution: 4`.
#   UNCONFIRMED: (1) that CityGaussian's one-block axis is the up axis, i.e. that our
#   ground-frame block_dim is [4, 5] / [3, 3]; (2) the aabb: CityGaussian's is in the
#   dataset's COLMAP frame while our `partition.aabb` is in the ground frame (third axis
#   up), so the boxes are kept here as comments, not passed; the partition then derives the
#   foreground from the cameras; (3) rubble's ε: 1.0 in the c9 config, 0.1 in the c12
#   ones; we use 0.1.
# * GauU-Scene: CityGaussian V2 configs (configs/citygsv2_smbu.yaml,
#   citygsv2_upper.yaml, citygsv2_lfls.yaml): block_dim [3,3,1] SMBU and CUHK upper
#   campus, [4,2,1] LFLS (third axis vertical there), down_sample_factor 3.4175. The
#   Russian Building settings were not found: UNCONFIRMED, the values below copy SMBU.
#   TSDF voxel_length 0.01 / sdf_trunc 0.04 / depth_trunc 2.0 are CityGaussian's GauU-Scene
#   mesh-extraction values as the project's mesh/metrics specification quotes them;
#   UNCONFIRMED here, and they are in CityGaussian V2's normalised scene units, so check
#   them against the scene's scale.
# * Mill-19 and UrbanScene3D have no ground-truth geometry: P/R/F1 are reported absent and
#   the TSDF uses the scene-derived defaults (depth_trunc = 2·radius, voxel = depth_trunc/1024).
name: citygaussian
pipeline: ../pipeline.yaml
data_root: /data
entries:
  - name: building
    note: "Mill-19; CityGaussian V1 c20: block_dim [4,1,5], aabb [-140,-100,0,-10,900,250], ε 0.1"
    dataset: {kind: mill19, path: mill19/building-pixsfm}
    set:
      import.resolution: 4
      partition.block_dim: [4, 5]
      partition.epsilon: 0.1
      # partition.aabb: CityGaussian's [-140, -100, 0, -10, 900, 250] is in another frame (see above)
  - name: rubble
    note: "Mill-19; CityGaussian V1 c9: block_dim [3,1,3], aabb [-50,-100,-135,50,300,-5], ε unconfirmed"
    dataset: {kind: mill19, path: mill19/rubble-pixsfm}
    set:
      import.resolution: 4
      partition.block_dim: [3, 3]
      partition.epsilon: 0.1
  - name: residence
    note: "UrbanScene3D; CityGaussian V1 c20: block_dim [4,1,5], aabb [-25,-200,-270,175,200,60], ε 0.08"
    dataset: {kind: urbanscene3d, path: urban_scene_3d/residence-pixsfm}
    set:
      import.resolution: 4
      partition.block_dim: [4, 5]
      partition.epsilon: 0.08
  - name: sci-art
    note: "UrbanScene3D; CityGaussian V1 c9: block_dim [3,1,3], aabb [-110,-500,-205,55,100,90], ε 0.05"
    dataset: {kind: urbanscene3d, path: urban_scene_3d/sci-art-pixsfm}
    set:
      import.resolution: 4
      partition.block_dim: [3, 3]
      partition.epsilon: 0.05
  - name: modern-building
    note: "GauU-Scene SMBU; CityGaussian V2: block_dim [3,3,1], ×1/3.4175; TSDF unconfirmed"
    dataset: {kind: gauu, path: GauU_Scene/SMBU}
    set: &gauu_3x3
      import.resolution: 3.4175
      partition.block_dim: [3, 3]
      mesh.voxel_length: 0.01
      mesh.sdf_trunc: 0.04
      mesh.depth_trunc: 2.0
  - name: upper-campus
    note: "GauU-Scene CUHK upper campus; CityGaussian V2: block_dim [3,3,1]; TSDF unconfirmed"
    dataset: {kind: gauu, path: GauU_Scene/CUHK_UPPER_COLMAP}
    set: *gauu_3x3
  - name: lower-campus
    note: "GauU-Scene LFLS; CityGaussian V2: block_dim [4,2,1]; TSDF unconfirmed"
    dataset: {kind: gauu, path: GauU_Scene/LFLS}
    set:
      import.resolution: 3.4175
      partition.block_dim: [4, 2]
      mesh.voxel_length: 0.01
      mesh.sdf_trunc: 0.04
      mesh.depth_trunc: 2.0
  - name: russian-building
    note: "GauU-Scene Russian Building; settings UNCONFIRMED (copied from SMBU)"
    dataset: {kind: gauu, path: GauU_Scene/Russian_Building}
    set: *gauu_3x3
