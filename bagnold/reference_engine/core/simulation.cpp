// Every instantiation of the engine, listed in one place: dimension x law x tangential model.
#include "simulation.hpp"

namespace bagnold {

namespace {

template <int D, class Law>
SimulationBase* make_with_law(const EngineSettings& s) {
    const ContactParameters& c = s.contact;
    if (c.mu == 0.0 || c.ks == 0.0) return new Simulation<D, Law, Frictionless>(s);
    if (c.tau_s == 0.0) return new Simulation<D, Law, ElasticFriction<false>>(s);
    return new Simulation<D, Law, ElasticFriction<true>>(s);
}

template <int D>
SimulationBase* make_with_dimension(const EngineSettings& s, const std::string& law) {
    if (law == "linear") return make_with_law<D, LinearLaw>(s);
    if (law == "hertz") return make_with_law<D, HertzLaw>(s);
    throw std::invalid_argument("contact law '" + law + "' is not one of 'linear', 'hertz'");
}

}  // namespace

SimulationBase* make_simulation(const EngineSettings& settings, const std::string& law) {
    if (settings.dimension == 3) return make_with_dimension<3>(settings, law);
    if (settings.dimension == 2) return make_with_dimension<2>(settings, law);
    throw std::invalid_argument("dimension " + std::to_string(settings.dimension) +
                                " is not 2 or 3");
}

}  // namespace bagnold
