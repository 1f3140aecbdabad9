// How a run ended, as numbers: which check stopped it, the quantity that check measured, the
// value it found, the bound it broke, the step and the particle concerned. The binding hands
// the record to Python as a bound struct (`_core.RunStatus`), and Python stores it in
// failure.json as a `RunFailure` (bagnold/rundir.py), so that no later stage has to parse
// the message: `describe` builds the message from the fields, for people only.
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>

namespace bagnold {

// Which check stopped a run; the values are those the binding reports as `outcome`.
enum class RunOutcome : int {
    completed = 0,
    non_finite_state = 1,      // a position, velocity or spin (or an overlap) is not finite
    overlap_beyond_bound = 2,  // max overlap > max_overlap_bound
    particle_escaped = 3,      // the pile spans too many cells in z
    box_too_small = 4,         // the periodic box is shorter than two neighbour cells
};

// The quantity a failed check measured. The names are the keys Python records
// (`RunFailure.quantity`): the series column, the per-particle array or the scene key.
enum class CheckedQuantity : int {
    none = 0,
    max_overlap = 1,       // the deepest overlap delta/d of the step (series.csv column)
    position = 2,          // a particle's position component
    velocity = 3,          // a particle's velocity component
    angular_velocity = 4,  // a particle's spin component
    z_span = 5,            // z extent of all particles, in units of d
    lx = 6,                // [box] lx
    ly = 7,                // [box] ly
};

inline const char* quantity_name(CheckedQuantity q) {
    switch (q) {
        case CheckedQuantity::none: return "none";
        case CheckedQuantity::max_overlap: return "max_overlap";
        case CheckedQuantity::position: return "position";
        case CheckedQuantity::velocity: return "velocity";
        case CheckedQuantity::angular_velocity: return "angular_velocity";
        case CheckedQuantity::z_span: return "z_span";
        case CheckedQuantity::lx: return "lx";
        case CheckedQuantity::ly: return "ly";
    }
    return "none";
}

struct RunStatus {
    long steps_done = 0;  // steps completed by this run() call
    RunOutcome outcome = RunOutcome::completed;
    CheckedQuantity quantity = CheckedQuantity::none;
    double value = std::numeric_limits<double>::quiet_NaN();  // what the check found
    double limit = std::numeric_limits<double>::quiet_NaN();  // the bound it broke
    long step = 0;                 // the engine's step count when the check failed
    std::int64_t particle_id = -1;  // the particle concerned; -1 when the check is global

    bool completed() const { return outcome == RunOutcome::completed; }
};

// The failed checks, one constructor each, so that each site states only its numbers.
inline RunStatus overlap_failure(double max_overlap, double bound, long step) {
    RunStatus s;
    // a NaN overlap is a non-finite state, not a deep contact: the pair loop met a NaN
    s.outcome = std::isfinite(max_overlap) ? RunOutcome::overlap_beyond_bound
                                           : RunOutcome::non_finite_state;
    s.quantity = CheckedQuantity::max_overlap;
    s.value = max_overlap;
    s.limit = bound;
    s.step = step;
    return s;
}

inline RunStatus non_finite_failure(CheckedQuantity quantity, double value, std::int64_t id,
                                    long step) {
    RunStatus s;
    s.outcome = RunOutcome::non_finite_state;
    s.quantity = quantity;
    s.value = value;
    s.step = step;
    s.particle_id = id;
    return s;
}

inline RunStatus escape_failure(double z_span, double limit, long step) {
    RunStatus s;
    s.outcome = RunOutcome::particle_escaped;
    s.quantity = CheckedQuantity::z_span;
    s.value = z_span;
    s.limit = limit;
    s.step = step;
    return s;
}

inline RunStatus box_failure(CheckedQuantity length, double value, double limit, long step) {
    RunStatus s;
    s.outcome = RunOutcome::box_too_small;
    s.quantity = length;
    s.value = value;
    s.limit = limit;
    s.step = step;
    return s;
}

// The message of a failed status, from its fields (std::to_string's fixed six digits, as
// every message of the engine has had). Empty for a completed run.
inline std::string describe(const RunStatus& s) {
    const std::string at = " at step " + std::to_string(s.step);
    switch (s.outcome) {
        case RunOutcome::completed: return "";
        case RunOutcome::overlap_beyond_bound:
            break;  // below, with a non-finite overlap
        case RunOutcome::non_finite_state:
            if (s.quantity == CheckedQuantity::max_overlap) break;
            return "non-finite " + std::string(s.quantity == CheckedQuantity::angular_velocity
                                                   ? "angular velocity"
                                                   : quantity_name(s.quantity)) +
                   " of particle id " + std::to_string(s.particle_id) + at;
        case RunOutcome::particle_escaped:
            return "a particle escaped: the pile spans " + std::to_string(s.value) +
                   " d in z, beyond " + std::to_string(s.limit) + " d (2^50 neighbour cells)" +
                   at;
        case RunOutcome::box_too_small:
            return "box too small: " + std::string(quantity_name(s.quantity)) + " = " +
                   std::to_string(s.value) + " must be at least 2 (d_max + skin) = " +
                   std::to_string(s.limit);
    }
    return "maximum overlap " + std::to_string(s.value) + " exceeds the bound " +
           std::to_string(s.limit) + at;
}

}  // namespace bagnold
