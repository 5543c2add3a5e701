// Label volume ray caster: vertex stage.
//
// The proxy geometry is the volume's bounding box in data coordinates
// (x = last array axis, voxel centres at integers, box -0.5 .. shape - 0.5).
// For each vertex we also hand the fragment stage the two points where the
// view ray through this vertex meets the near and the far clipping plane,
// expressed back in data coordinates.  Interpolated across the face and
// divided by w in the fragment stage, they give the exact view ray of every
// pixel, for orthographic and perspective projections alike.
//
// No {{name}} placeholders (see render/_shaders.py); $to_camera, $from_camera
// and $transform are vispy's own template variables, filled by vispy with the
// view's transform functions when it compiles the program.

attribute vec3 a_position;

varying vec3 v_position;   // data coordinates of this point of the box surface
varying vec4 v_nearpos;    // ray meets the near plane (homogeneous, data coordinates)
varying vec4 v_farpos;     // ray meets the far plane (homogeneous, data coordinates)

void main() {
    v_position = a_position;

    // visual -> document ("camera") coordinates, where z in [-w, w] is the
    // clip range; move the point onto the near and the far plane and map back.
    vec4 cam = $to_camera(vec4(a_position, 1.0));
    vec4 on_near = cam;
    on_near.z = -cam.w;
    vec4 on_far = cam;
    on_far.z = cam.w;
    v_nearpos = $from_camera(on_near);
    v_farpos = $from_camera(on_far);

    gl_Position = $transform(vec4(a_position, 1.0));
}
