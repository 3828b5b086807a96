# The mixed-model oracle of server/src/stats (oracle_tests): lme4's REML fit
# of y ~ system + (1 | participant) with lmerTest's Satterthwaite degrees
# of freedom, on the CSV given as the first argument (columns participant,
# system, y; system's first level is the reference), and one extra
# contrast: the second system against the third.
#
# The optimiser's tolerances are tightened far below lme4's defaults, so
# that the oracle's θ is the optimum to better than the 1e-6 compared; a
# fit whose criterion is no lower than at the bound is refitted there.
# Prints `name value` lines, values with 17 significant digits. Given
# several CSVs (R starts once: loading lmerTest takes seconds), each file's
# lines follow a `file NAME` line; a model that cannot be fitted prints
# `error MESSAGE` instead.
suppressPackageStartupMessages(library(lmerTest))
args <- commandArgs(trailingOnly = TRUE)
control <- lmerControl(
    optimizer = "nloptwrap",
    optCtrl = list(xtol_abs = 1e-14, ftol_abs = 1e-16, xtol_rel = 0, ftol_rel = 0, maxeval = 100000),
    check.conv.singular = "ignore"
)
out <- function(name, value) cat(name, sprintf("%.17g", value), "\n")
oracle <- function(file) {
data <- read.csv(file, colClasses = c("character", "character", "numeric"))
data$system <- factor(data$system, levels = unique(data$system))
model <- lmer(y ~ system + (1 | participant), data = data, REML = TRUE, control = control)
# Near its bound the criterion can be flat to rounding, and nloptwrap then
# stops short of it (NLOPT_ROUNDOFF_LIMITED). The bound is the optimum when
# the criterion is no higher there: refit at θ = 0, without optimising.
if (as.function(model)(0) <= REMLcrit(model)) {
    model <- lmer(y ~ system + (1 | participant), data = data, REML = TRUE, start = list(theta = 0),
                  control = lmerControl(optimizer = NULL, check.conv.singular = "ignore"))
}
out("theta", getME(model, "theta")[[1]])
out("sigma", sigma(model))
out("reml_criterion", REMLcrit(model))
out("singular", as.numeric(isSingular(model)))
table <- coef(summary(model, ddf = "Satterthwaite"))
for (i in seq_len(nrow(table))) {
    out(sprintf("coef%d_estimate", i - 1), table[i, "Estimate"])
    out(sprintf("coef%d_se", i - 1), table[i, "Std. Error"])
    out(sprintf("coef%d_df", i - 1), table[i, "df"])
    out(sprintf("coef%d_t", i - 1), table[i, "t value"])
    out(sprintf("coef%d_p", i - 1), table[i, "Pr(>|t|)"])
}
L <- rep(0, nrow(table))
L[2] <- 1
L[3] <- -1
contrast <- contest(model, L, joint = FALSE, ddf = "Satterthwaite")
out("contrast_estimate", contrast$Estimate)
out("contrast_se", contrast$"Std. Error")
out("contrast_df", contrast$df)
out("contrast_t", contrast$"t value")
out("contrast_p", contrast$"Pr(>|t|)")
}
for (file in args) {
    if (length(args) > 1) cat("file", file, "\n")
    tryCatch(oracle(file), error = function(e) cat("error", gsub("\n", " ", conditionMessage(e)), "\n"))
}
