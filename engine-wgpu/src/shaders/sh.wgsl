// Real SH basis up to degree 3 and its gradient, as urbangs_engine::sh.

// C0, C1, C2_0..4 and C3_0..6 are prepended from urbangs_engine::sh
// (constants.rs).

fn sh_basis(degree: u32, d: vec3<f32>, out: ptr<function, array<f32, 16>>) {
    let x = d.x; let y = d.y; let z = d.z;
    (*out)[0] = C0;
    if degree >= 1u {
        (*out)[1] = -C1 * y;
        (*out)[2] = C1 * z;
        (*out)[3] = -C1 * x;
    }
    if degree >= 2u {
        let xx = x * x; let yy = y * y; let zz = z * z;
        (*out)[4] = C2_0 * x * y;
        (*out)[5] = C2_1 * y * z;
        (*out)[6] = C2_2 * (2.0 * zz - xx - yy);
        (*out)[7] = C2_3 * x * z;
        (*out)[8] = C2_4 * (xx - yy);
    }
    if degree >= 3u {
        let xx = x * x; let yy = y * y; let zz = z * z;
        (*out)[9] = C3_0 * y * (3.0 * xx - yy);
        (*out)[10] = C3_1 * x * y * z;
        (*out)[11] = C3_2 * y * (4.0 * zz - xx - yy);
        (*out)[12] = C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
        (*out)[13] = C3_4 * x * (4.0 * zz - xx - yy);
        (*out)[14] = C3_5 * z * (xx - yy);
        (*out)[15] = C3_6 * x * (xx - 3.0 * yy);
    }
}

fn sh_basis_grad(degree: u32, d: vec3<f32>, g: ptr<function, array<vec3<f32>, 16>>) {
    let x = d.x; let y = d.y; let z = d.z;
    for (var k = 0; k < 16; k++) { (*g)[k] = vec3<f32>(0.0); }
    if degree >= 1u {
        (*g)[1] = vec3<f32>(0.0, -C1, 0.0);
        (*g)[2] = vec3<f32>(0.0, 0.0, C1);
        (*g)[3] = vec3<f32>(-C1, 0.0, 0.0);
    }
    if degree >= 2u {
        (*g)[4] = vec3<f32>(C2_0 * y, C2_0 * x, 0.0);
        (*g)[5] = vec3<f32>(0.0, C2_1 * z, C2_1 * y);
        (*g)[6] = vec3<f32>(-2.0 * C2_2 * x, -2.0 * C2_2 * y, 4.0 * C2_2 * z);
        (*g)[7] = vec3<f32>(C2_3 * z, 0.0, C2_3 * x);
        (*g)[8] = vec3<f32>(2.0 * C2_4 * x, -2.0 * C2_4 * y, 0.0);
    }
    if degree >= 3u {
        let xx = x * x; let yy = y * y; let zz = z * z;
        (*g)[9] = vec3<f32>(C3_0 * 6.0 * x * y, C3_0 * (3.0 * xx - 3.0 * yy), 0.0);
        (*g)[10] = vec3<f32>(C3_1 * y * z, C3_1 * x * z, C3_1 * x * y);
        (*g)[11] = vec3<f32>(-2.0 * C3_2 * x * y, C3_2 * (4.0 * zz - xx - 3.0 * yy), 8.0 * C3_2 * y * z);
        (*g)[12] = vec3<f32>(-6.0 * C3_3 * x * z, -6.0 * C3_3 * y * z, C3_3 * (6.0 * zz - 3.0 * xx - 3.0 * yy));
        (*g)[13] = vec3<f32>(C3_4 * (4.0 * zz - 3.0 * xx - yy), -2.0 * C3_4 * x * y, 8.0 * C3_4 * x * z);
        (*g)[14] = vec3<f32>(2.0 * C3_5 * x * z, -2.0 * C3_5 * y * z, C3_5 * (xx - yy));
        (*g)[15] = vec3<f32>(C3_6 * (3.0 * xx - 3.0 * yy), -6.0 * C3_6 * x * y, 0.0);
    }
}
