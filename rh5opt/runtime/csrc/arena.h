/*
 * The runtime's bump allocator (internal: included by solver.c and outer.c, not part of the
 * ABI in rh5_runtime.h; `rh5opt export-c` copies it with the other runtime files).
 *
 * A layout function runs twice over the same sequence of takes: first with base NULL, to
 * count the bytes a workspace needs (every block starts on a 64-byte boundary, so the
 * count includes the padding), then over the caller's block of that size, to place the
 * pointers. Nothing is allocated; the caller owns the memory.
 */
#ifndef RH5_ARENA_H
#define RH5_ARENA_H

#include <stdint.h>

typedef struct {
    char *base;   /* the caller's memory, or NULL to count only */
    int64_t used; /* bytes taken so far (with the alignment padding) */
} rh5_arena;

/* The next 64-byte-aligned block of `bytes` (none for bytes <= 0): its address, or NULL
   while counting. */
static inline void *rh5_arena_take(rh5_arena *a, int64_t bytes)
{
    const int64_t start = (a->used + 63) & ~(int64_t)63;
    a->used = start + (bytes > 0 ? bytes : 0);
    return a->base ? (void *)(a->base + start) : NULL;
}

/* The first 64-byte boundary in the caller's block `mem` (a workspace size includes the
   64 bytes of slack this may skip). */
static inline char *rh5_arena_align(void *mem)
{
    char *base = (char *)mem;
    const uintptr_t mis = (uintptr_t)base % 64;
    return mis ? base + (64 - mis) : base;
}

/* n elements of type. */
#define RH5_TAKE(a, type, n) ((type *)rh5_arena_take((a), (int64_t)sizeof(type) * (int64_t)(n)))
/* n elements of type, at least one (a block of its own even for n == 0). */
#define RH5_TAKE_NONEMPTY(a, type, n) RH5_TAKE(a, type, (n) > 0 ? (n) : 1)

#endif
