// @NAME@: count the visible objects matching a name. A lightplanner skill in C.
//
// `lightplanner build .` generates the bindings (build/bindings/perception_pack.h, from
// wit-bindgen's C generator for the `perception-pack` world of wit/since_v0.2.0/skill.wit: the pack can
// look, not move), compiles this file with clang against wasi-libc and makes the module a
// component: build/@PACK@.wasm. The host has validated the arguments against @NAME@.json
// before `invoke` runs; PARAMETERS must stay equal to that file's "parameters"
// (`lightplanner check` compares them).

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "perception_pack.h"

#define SKILL "@NAME@"
#define DESCRIPTION                                                                              \
    "Count the visible objects matching a name. Returns how many were found and their bounding " \
    "boxes [x0, y0, x1, y1] in pixels."
#define PARAMETERS                                                                                  \
    "{\"type\":\"object\",\"additionalProperties\":false,\"properties\":{\"object\":{\"type\":"     \
    "\"string\",\"minLength\":1,\"maxLength\":64,\"description\":\"What to count, e.g. \\\"block\\\" " \
    "or \\\"red block\\\".\"}},\"required\":[\"object\"]}"

typedef exports_lightplanner_skill_skill_outcome_t outcome;

static void set_failed(outcome *ret, const char *feedback) {
    ret->status = LIGHTPLANNER_SKILL_TYPES_STATUS_FAILED;
    ret->result.is_some = false;
    ret->feedback.is_some = true;
    perception_pack_string_dup(&ret->feedback.val, feedback);
}

// The value of "object" in the (validated) arguments: {"object": "..."}.
static bool object_name(const char *json, size_t len, char *out, size_t cap) {
    const char *key = strstr(json, "\"object\"");
    if (!key) return false;
    const char *p = strchr(key + 8, '"');
    if (!p) return false;
    size_t n = 0;
    for (p++; p < json + len && *p != '"'; p++) {
        if (*p == '\\' && p + 1 < json + len) p++;
        if (n + 1 >= cap) return false;
        out[n++] = *p;
    }
    out[n] = '\0';
    return n > 0;
}

static void count(const char *args, size_t len, outcome *ret) {
    char query[128];
    char *text = malloc(len + 1);  // NUL-terminated copy for the string functions
    if (!text) abort();
    memcpy(text, args, len);
    text[len] = '\0';
    bool ok = object_name(text, len, query, sizeof query);
    free(text);
    if (!ok) {
        set_failed(ret, "@NAME@ needs an object name");
        return;
    }
    perception_pack_string_t q;
    perception_pack_string_set(&q, query);
    lightplanner_skill_perception_list_detection_t found;
    lightplanner_skill_perception_capability_error_t err;
    if (!lightplanner_skill_perception_detect(&q, &found, &err)) {
        char msg[256];
        perception_pack_string_t *reason = &err.val.denied;  // every case carries a string
        snprintf(msg, sizeof msg, "detection failed: %.*s", (int)reason->len, (const char *)reason->ptr);
        lightplanner_skill_perception_capability_error_free(&err);
        set_failed(ret, msg);
        return;
    }
    if (found.len == 0) {
        char msg[192];
        snprintf(msg, sizeof msg, "no %s is visible", query);
        lightplanner_skill_perception_list_detection_free(&found);
        set_failed(ret, msg);
        return;
    }
    size_t cap = 64 + found.len * 48, used = 0;
    char *result = malloc(cap);
    if (!result) abort();
    used += snprintf(result + used, cap - used, "{\"count\":%zu,\"boxes\":[", found.len);
    for (size_t i = 0; i < found.len; i++) {
        lightplanner_skill_types_pixel_box_t *b = &found.ptr[i].bbox;
        used += snprintf(result + used, cap - used, "%s[%.0f,%.0f,%.0f,%.0f]", i ? "," : "", b->x0, b->y0, b->x1, b->y1);
    }
    snprintf(result + used, cap - used, "]}");
    char feedback[192];
    snprintf(feedback, sizeof feedback, "%zu %s found", found.len, query);
    lightplanner_skill_perception_list_detection_free(&found);
    ret->status = LIGHTPLANNER_SKILL_TYPES_STATUS_SUCCESS;
    ret->result.is_some = true;
    perception_pack_string_dup(&ret->result.val, result);
    free(result);
    ret->feedback.is_some = true;
    perception_pack_string_dup(&ret->feedback.val, feedback);
}

void exports_lightplanner_skill_skill_list_skills(exports_lightplanner_skill_skill_list_skill_info_t *ret) {
    // The host frees the list after the call (post-return): everything in it is heap memory.
    exports_lightplanner_skill_skill_skill_info_t *info = malloc(sizeof *info);
    if (!info) abort();
    perception_pack_string_dup(&info->name, SKILL);
    perception_pack_string_dup(&info->description, DESCRIPTION);
    perception_pack_string_dup(&info->parameters, PARAMETERS);
    ret->ptr = info;
    ret->len = 1;
}

void exports_lightplanner_skill_skill_invoke(perception_pack_string_t *name, perception_pack_string_t *args,
                                             outcome *ret) {
    if (name->len != strlen(SKILL) || memcmp(name->ptr, SKILL, name->len) != 0) {
        char msg[160];
        snprintf(msg, sizeof msg, "this pack has no skill named '%.*s'", (int)name->len, (const char *)name->ptr);
        set_failed(ret, msg);
        return;
    }
    count((const char *)args->ptr, args->len, ret);
}
