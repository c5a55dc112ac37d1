# What the closed loop estimates of the limb, where it differs from the model: values and
# standard deviations, SI units (kappa_f, kappa_e [N*m/rad], inertia [kg*m^2],
# viscosity_ratio [s], external_torque [N*m], flexion positive).

string[] names       # kappa_f, kappa_e, inertia, viscosity_ratio, external_torque
float64[] values
float64[] std
uint32 samples       # residuals used so far (0: nothing estimated yet, the prior)
