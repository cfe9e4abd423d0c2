// push: slide an object across the table with the closed gripper. A lightplanner skill in C.
//
// Bindings come from wit-bindgen's C generator for the `motion-pack` world (perception, arm,
// log); `lightplanner build plugins/push` generates them, compiles this with clang against
// wasi-libc and makes the module a component. Everything physical goes through the host's
// capabilities: the host checks every arm command against the robot's safety envelope, and
// the world (the simulator, or a real table) decides whether the object slides or is blocked.
//
// The motion: find the object's centre and extent from its box and the depth map, lower
// the closed gripper 3 cm behind the object's face (opposite `direction`), move along
// `direction` by 3 cm + `distance` at low speed (contact after 3 cm, then the push), lift and
// go home.

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "json.h"
#include "motion_pack.h"

#define SKILL "push"
#define DESCRIPTION                                                                                  \
    "Slide an object across the table with the closed gripper: the tool comes down behind the "   \
    "object and pushes it `distance` metres towards `direction`. Refused when the object would " \
    "leave the table or run into another object."
// Must equal schemas/skills/push.json's "parameters" (lightplanner check compares them).
#define PARAMETERS                                                                                          \
    "{\"type\":\"object\",\"additionalProperties\":false,\"properties\":{"                                  \
    "\"object\":{\"type\":\"string\",\"minLength\":1,\"maxLength\":64,"                                     \
    "\"description\":\"The object to push, e.g. \\\"red block\\\".\"},"                                     \
    "\"box\":{\"type\":\"array\",\"description\":\"Bounding box [x0, y0, x1, y1] in image pixels, copied " \
    "from a detection result.\",\"x-lightplanner-source\":\"detection\",\"prefixItems\":["                   \
    "{\"type\":\"number\",\"minimum\":0,\"maximum\":640},{\"type\":\"number\",\"minimum\":0,\"maximum\":480}," \
    "{\"type\":\"number\",\"minimum\":0,\"maximum\":640},{\"type\":\"number\",\"minimum\":0,\"maximum\":480}]," \
    "\"items\":false,\"minItems\":4,\"maxItems\":4},"                                                       \
    "\"direction\":{\"type\":\"number\",\"minimum\":-180,\"maximum\":360,\"description\":\"Direction in the " \
    "table plane, degrees: 0 pushes away from the robot, 90 to its left, -90 (or 270) to its right, 180 "    \
    "towards it.\"},"                                                                                       \
    "\"distance\":{\"type\":\"number\",\"minimum\":0.01,\"maximum\":0.2,\"description\":\"How far to slide " \
    "the object, metres (0.01 to 0.20).\"}},"                                                               \
    "\"required\":[\"object\",\"box\",\"direction\",\"distance\"]}"

// Gap between the tool and the object's face before the push, metres.
#define PI 3.14159265358979323846
#define CLEARANCE 0.03
// Height the tool travels at between the table and the push, metres.
#define SAFE_Z 0.20
#define TRAVEL_SPEED 0.20
#define PUSH_SPEED 0.05

typedef lightplanner_skill_types_capability_error_t cap_error;
typedef exports_lightplanner_skill_skill_outcome_t outcome;

static void set_failed(outcome *ret, const char *feedback) {
    ret->status = LIGHTPLANNER_SKILL_TYPES_STATUS_FAILED;
    ret->result.is_some = false;
    ret->feedback.is_some = true;
    motion_pack_string_dup(&ret->feedback.val, feedback);
}

// "what failed: the capability's reason", then the error is freed.
static void fail_with(outcome *ret, const char *what, cap_error *err) {
    static const char *kinds[] = {"denied", "refused", "timed out", "unavailable"};
    char msg[512];
    motion_pack_string_t *reason = &err->val.denied;  // every case carries a string
    snprintf(msg, sizeof msg, "%s: %s (%.*s)", what, kinds[err->tag & 3], (int)reason->len, (const char *)reason->ptr);
    lightplanner_skill_types_capability_error_free(err);
    set_failed(ret, msg);
}

static void log_info(const char *message) {
    motion_pack_string_t s;
    motion_pack_string_set(&s, message);
    lightplanner_skill_log_log(LIGHTPLANNER_SKILL_TYPES_LEVEL_INFO, &s);
}

static bool point_at_pixel(double u, double v, lightplanner_skill_types_vec3_t *p, cap_error *err) {
    return lightplanner_skill_perception_pixel_to_point(u, v, p, err);
}

static bool move_to(double x, double y, double z, double speed, cap_error *err) {
    lightplanner_skill_types_pose_t target = {x, y, z, PI, 0.0, 0.0};
    return lightplanner_skill_arm_move_linear(&target, speed, err);
}

// Lift to the travel height and go home, whatever happened before (errors ignored: the
// host halts the arm on a fault, and the outcome already says what went wrong).
static void retreat(void) {
    cap_error err;
    lightplanner_skill_types_pose_t pose;
    if (lightplanner_skill_arm_current_pose(&pose, &err)) {
        if (!move_to(pose.x, pose.y, SAFE_Z, TRAVEL_SPEED, &err)) lightplanner_skill_types_capability_error_free(&err);
    } else {
        lightplanner_skill_types_capability_error_free(&err);
    }
    if (!lightplanner_skill_arm_home(&err)) lightplanner_skill_types_capability_error_free(&err);
    lightplanner_skill_types_gripper_state_t state;
    if (!lightplanner_skill_arm_open_gripper(&state, &err)) lightplanner_skill_types_capability_error_free(&err);
}

static void push(const char *args, size_t len, outcome *ret) {
    char object[128];
    double box[4], direction, distance;
    if (!json_string(args, len, "object", object, sizeof object) || !json_numbers(args, len, "box", box, 4) ||
        !json_number(args, len, "direction", &direction) || !json_number(args, len, "distance", &distance)) {
        set_failed(ret, "push needs object, box [x0, y0, x1, y1], direction (degrees) and distance (metres)");
        return;
    }
    double u = (box[0] + box[2]) / 2, v = (box[1] + box[3]) / 2;
    cap_error err;
    lightplanner_skill_types_vec3_t centre;
    double depth;
    if (!point_at_pixel(u, v, &centre, &err) || !lightplanner_skill_perception_depth_at(u, v, &depth, &err)) {
        return fail_with(ret, "no depth at the box centre", &err);
    }
    // The camera looks straight down: a box side of n pixels at the object's top (depth d)
    // spans n * d / f metres; image columns run along the robot's y, rows along its x.
    lightplanner_skill_types_camera_info_t camera;
    lightplanner_skill_perception_camera(&camera);
    double half_y = (box[2] - box[0]) * depth / camera.fx / 2;
    double half_x = (box[3] - box[1]) * depth / camera.fy / 2;
    double height = centre.z;
    if (height < 0.01) {
        set_failed(ret, "the box centre is on the table, not on an object: detect the object again");
        return;
    }
    double rad = direction * PI / 180.0, dx = cos(rad), dy = sin(rad);
    double reach = fabs(dx) * half_x + fabs(dy) * half_y;  // centre to face along the push
    double sx = centre.x - dx * (reach + CLEARANCE), sy = centre.y - dy * (reach + CLEARANCE);
    double z = fmin(0.02, height / 2);
    char msg[256];

    if (!move_to(sx, sy, SAFE_Z, TRAVEL_SPEED, &err)) return fail_with(ret, "cannot reach above the start", &err);
    lightplanner_skill_types_gripper_state_t state;
    if (!lightplanner_skill_arm_close_gripper(&state, &err)) {
        retreat();
        return fail_with(ret, "cannot close the gripper", &err);
    }
    if (state.holding) {
        retreat();
        set_failed(ret, "the gripper is holding something; put it down before pushing");
        return;
    }
    if (!move_to(sx, sy, z, TRAVEL_SPEED / 2, &err)) {
        retreat();
        return fail_with(ret, "cannot lower the gripper behind the object", &err);
    }
    lightplanner_skill_types_pose_t at;
    if (!lightplanner_skill_arm_current_pose(&at, &err)) {
        retreat();
        return fail_with(ret, "cannot read the tool pose", &err);
    }
    if (at.z > z + 0.005) {
        retreat();
        snprintf(msg, sizeof msg, "something %.1f cm high is behind the %s: no room to lower the gripper", at.z * 100,
                 object);
        set_failed(ret, msg);
        return;
    }
    log_info("push: gripper down behind the object, pushing");
    double ex = sx + dx * (CLEARANCE + distance), ey = sy + dy * (CLEARANCE + distance);
    if (!move_to(ex, ey, z, PUSH_SPEED, &err)) {
        retreat();
        return fail_with(ret, "the push stopped", &err);
    }
    retreat();
    double nx = centre.x + dx * distance, ny = centre.y + dy * distance;
    char result[160];
    snprintf(result, sizeof result, "{\"distance\":%.3f,\"direction\":%.1f,\"to\":[%.3f,%.3f]}", distance, direction, nx,
             ny);
    snprintf(msg, sizeof msg, "pushed the %s %.1f cm towards %.0f degrees; its centre is now near (%.3f, %.3f)", object,
             distance * 100, direction, nx, ny);
    ret->status = LIGHTPLANNER_SKILL_TYPES_STATUS_SUCCESS;
    ret->result.is_some = true;
    motion_pack_string_dup(&ret->result.val, result);
    ret->feedback.is_some = true;
    motion_pack_string_dup(&ret->feedback.val, msg);
}

void exports_lightplanner_skill_skill_list_skills(exports_lightplanner_skill_skill_list_skill_info_t *ret) {
    // The host frees the list after the call (post-return): everything in it is heap memory.
    exports_lightplanner_skill_skill_skill_info_t *info = malloc(sizeof *info);
    if (!info) abort();
    motion_pack_string_dup(&info->name, SKILL);
    motion_pack_string_dup(&info->description, DESCRIPTION);
    motion_pack_string_dup(&info->parameters, PARAMETERS);
    ret->ptr = info;
    ret->len = 1;
}

void exports_lightplanner_skill_skill_invoke(motion_pack_string_t *name, motion_pack_string_t *args, outcome *ret) {
    if (name->len != strlen(SKILL) || memcmp(name->ptr, SKILL, name->len) != 0) {
        char msg[160];
        snprintf(msg, sizeof msg, "this pack has no skill named '%.*s'", (int)name->len, (const char *)name->ptr);
        set_failed(ret, msg);
        return;
    }
    push((const char *)args->ptr, args->len, ret);
}
