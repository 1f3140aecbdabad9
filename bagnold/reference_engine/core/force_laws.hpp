// The one list of force laws the engine is compiled for, and dispatch by a law's name.
//
// Adding a law: write its policy struct (name, factor, normal_energy; see contact_law.hpp)
// and add it to ForceLaws below. simulation.cpp instantiates the engine for every law in
// the list, the binding dispatches the scene's `contact.law` string through it and lists
// the names in `_core.force_laws`; nothing else in C++ names a law.
#pragma once

#include <string>

#include "contact_law.hpp"

namespace bagnold {

template <class... Laws>
struct LawList {};

using ForceLaws = LawList<LinearLaw, HertzLaw, HookeMassDampedLaw, HertzMindlinYadeLaw>;

// Calls visit(Law{}) for the law of the list whose name is `name`; false if none is.
template <class... Laws, class Visit>
bool visit_law_named(LawList<Laws...>, const std::string& name, Visit&& visit) {
    return ((name == Laws::name ? (visit(Laws{}), true) : false) || ...);
}

// "'linear', 'hertz'", for error messages.
template <class... Laws>
std::string quoted_law_names(LawList<Laws...>) {
    std::string out;
    ((out += (out.empty() ? "'" : ", '") + std::string(Laws::name) + "'"), ...);
    return out;
}

}  // namespace bagnold
