/* The FMU-state functions (get, set, free, serialize, deserialize: rollback) of the
 * FMI 2.0 and 3.0 wrappers, defined once: a state is a heap copy of the store
 * (store_save, store_from_bytes in store.c). A wrapper includes this after its Inst,
 * fail() and INST(fn) and expands FMU_STATE_FUNCTIONS with its own type and function
 * names (FMI 2.0 spells them fmi2GetFMUstate, FMI 3.0 fmi3GetFMUState). */
#ifndef HYCOSIM_STATE_H
#define HYCOSIM_STATE_H

#include <stdlib.h>
#include <string.h>

#include "store.h"

#define FMU_STATE_FUNCTIONS(Instance, State, Byte, Status, OK, ERROR, GET, SET, FREE, SIZE, \
                            SERIALIZE, DESERIALIZE)                                         \
    Status GET(Instance c, State *state) {                                                  \
        INST(#GET);                                                                         \
        void *copy = store_save(&i->s, *state);                                             \
        if (!copy) return fail(i, #GET, "out of memory");                                   \
        *state = copy;                                                                      \
        return OK;                                                                          \
    }                                                                                       \
    Status SET(Instance c, State state) {                                                   \
        if (!c || !state) return ERROR;                                                     \
        ((Inst *)c)->s = *(Store *)state;                                                   \
        return OK;                                                                          \
    }                                                                                       \
    Status FREE(Instance c, State *state) {                                                 \
        (void)c;                                                                            \
        free(*state);                                                                       \
        *state = NULL;                                                                      \
        return OK;                                                                          \
    }                                                                                       \
    Status SIZE(Instance c, State state, size_t *size) {                                    \
        (void)c; (void)state;                                                               \
        *size = sizeof(Store);                                                              \
        return OK;                                                                          \
    }                                                                                       \
    Status SERIALIZE(Instance c, State state, Byte bytes[], size_t size) {                  \
        if (size != sizeof(Store) || !state) return fail((Inst *)c, #SERIALIZE, "bad size"); \
        memcpy(bytes, state, size);                                                         \
        return OK;                                                                          \
    }                                                                                       \
    Status DESERIALIZE(Instance c, const Byte bytes[], size_t size, State *state) {         \
        void *copy = store_from_bytes(bytes, size, *state);                                 \
        if (!copy)                                                                          \
            return fail((Inst *)c, #DESERIALIZE, "the bytes are not a state of this model"); \
        *state = copy;                                                                      \
        return OK;                                                                          \
    }

#endif
