// Every instantiation of the engine, made in one place: dimension x force law (the list
// in force_laws.hpp) x tangential model x integrator.
#include "simulation.hpp"

#include "force_laws.hpp"

namespace bagnold {

namespace {

template <int D, class Law, class Tangential, bool Mixed>
std::unique_ptr<SimulationBase> make_with_precision(const EngineSettings& s) {
    if (s.integrator == Integrator::gear3)
        return std::make_unique<Simulation<D, Law, Tangential, GearFourValue, Mixed>>(s);
    return std::make_unique<Simulation<D, Law, Tangential, VelocityVerlet, Mixed>>(s);
}

// precision = mixed exists for the laws and tangential models with a float kernel
// (force_loop.hpp, has_mixed_kernel); any other is refused by name.
template <int D, class Law, class Tangential>
std::unique_ptr<SimulationBase> make_with_tangential(const EngineSettings& s) {
    if (s.precision == Precision::mixed) {
        if constexpr (has_mixed_kernel<Law, Tangential>) {
            return make_with_precision<D, Law, Tangential, true>(s);
        } else {
            throw std::invalid_argument(
                std::string("engine setting precision = 'mixed': no float kernel for contact "
                            "law '") + Law::name + "' with tangential model '" +
                Tangential::name + "'; allowed: the laws 'linear' and 'hertz' (Eqs 4 and 6), "
                "or precision = 'double'");
        }
    }
    return make_with_precision<D, Law, Tangential, false>(s);
}

// The tangential policy follows from the constants and the law: no force without both mu
// and ks, the damping term of Eq 6 only with tau_s; Eqs 4 and 6 (ElasticFriction), or the
// law's incremental shear (IncrementalFriction, a law with incremental_shear).
template <int D, class Law>
std::unique_ptr<SimulationBase> make_with_law(const EngineSettings& s) {
    const ContactParameters& c = s.contact;
    if (c.mu == 0.0 || c.ks == 0.0) return make_with_tangential<D, Law, Frictionless>(s);
    if constexpr (has_incremental_shear<Law>::value) {
        if (c.tau_s == 0.0)
            return make_with_tangential<D, Law, IncrementalFriction<Law, false>>(s);
        return make_with_tangential<D, Law, IncrementalFriction<Law, true>>(s);
    } else {
        if (c.tau_s == 0.0) return make_with_tangential<D, Law, ElasticFriction<false>>(s);
        return make_with_tangential<D, Law, ElasticFriction<true>>(s);
    }
}

template <int D>
std::unique_ptr<SimulationBase> make_with_dimension(const EngineSettings& s,
                                                    const std::string& law) {
    std::unique_ptr<SimulationBase> made;
    const bool known = visit_law_named(ForceLaws{}, law, [&](auto law_policy) {
        made = make_with_law<D, decltype(law_policy)>(s);
    });
    if (!known)
        throw std::invalid_argument("contact law '" + law + "' is not one of " +
                                    quoted_law_names(ForceLaws{}));
    return made;
}

template <class... Laws>
std::vector<std::string> names_of(LawList<Laws...>) {
    return {Laws::name...};
}

}  // namespace

std::unique_ptr<SimulationBase> make_simulation(const EngineSettings& settings,
                                                const std::string& law) {
    validate_settings(settings);  // before dispatching on the dimension it holds
    if (settings.dimension == 3) return make_with_dimension<3>(settings, law);
    if (settings.dimension == 2) return make_with_dimension<2>(settings, law);
    throw std::invalid_argument("dimension " + std::to_string(settings.dimension) +
                                " is not 2 or 3");
}

std::vector<std::string> force_law_names() { return names_of(ForceLaws{}); }

}  // namespace bagnold
