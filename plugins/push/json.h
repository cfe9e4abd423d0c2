// The few JSON reads a skill needs: one top-level object, its keys looked up by name.
// The host has validated the arguments against the skill's schema before `invoke` runs, so
// these only have to be correct on valid input and fail safely (return false) on anything else.
#ifndef PUSH_JSON_H
#define PUSH_JSON_H

#include <stdbool.h>
#include <stddef.h>

// Copy the string member `key` (escapes other than \" and \\ unsupported) into `out`.
bool json_string(const char *json, size_t len, const char *key, char *out, size_t cap);
// The number member `key`.
bool json_number(const char *json, size_t len, const char *key, double *out);
// The array member `key` of exactly `n` numbers.
bool json_numbers(const char *json, size_t len, const char *key, double *out, size_t n);

#endif
