// The rotation matrix of a unit quaternion (w, x, y, z), columns first:
// `rotation(q) * v` rotates v as glam's `Quat * Vec3` does. Shared by the
// projection (footprint.wgsl) and the split samples (densify.wgsl).

fn rotation(w: f32, x: f32, y: f32, z: f32) -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}
