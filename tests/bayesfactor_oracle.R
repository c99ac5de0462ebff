# The oracle for learner/bayes.py: R's BayesFactor (Morey & Rouder; Debian r-cran-bayesfactor)
# on the data sets of tests/data/bayesfactor_oracle.json.
#
#   Rscript tests/bayesfactor_oracle.R IN.json OUT.json [ITERATIONS] [METHODS]
#
# IN.json: {"datasets": [...]}, each either
#   {"name", "kind": "anova", "y": [...], "factors": {"a": [...], ...}, "fixed": ["a", "b"], "random": ["s"]}
#   {"name", "kind": "ttest", "type": "paired" | "independent" | "one-sample", "x": [...], "y": [...], "mu": 0}
# OUT.json: per data set and sampling method ("auto" is anovaBF's default), every model's
# natural-log Bayes factor against anovaBF's denominator (the random effects alone, or the
# intercept) and BayesFactor's proportional error; for t-tests ttestBF's (quadrature).
# Default priors throughout: rscaleFixed "medium" (1/2), rscaleRandom "nuisance" (1),
# ttestBF rscale "medium" (sqrt(2)/2). set.seed(1) before each call.
suppressMessages({
  library(BayesFactor)
  library(jsonlite)
})
args <- commandArgs(trailingOnly = TRUE)
input <- fromJSON(args[1], simplifyVector = FALSE)
iterations <- if (length(args) >= 3) as.integer(args[3]) else 10000L
methods <- if (length(args) >= 4) strsplit(args[4], ",")[[1]] else c("auto")

one_anova <- function(d, method) {
  df <- data.frame(y = unlist(d$y))
  for (f in names(d$factors)) df[[f]] <- factor(unlist(d$factors[[f]]))
  fixed <- unlist(d$fixed)
  random <- unlist(d$random)
  rhs <- paste(fixed, collapse = " * ")
  if (length(random)) rhs <- paste(rhs, "+", paste(random, collapse = " + "))
  set.seed(1)
  bf <- anovaBF(as.formula(paste("y ~", rhs)), data = df, whichRandom = if (length(random)) random else NULL,
                iterations = iterations, method = method, progress = FALSE)
  e <- extractBF(bf, logbf = TRUE)
  setNames(lapply(seq_len(nrow(e)), function(i) list(log_bf = e$bf[i], error = e$error[i])), rownames(e))
}

one_ttest <- function(d) {
  x <- unlist(d$x)
  set.seed(1)
  bf <- switch(d$type,
    "paired" = ttestBF(x = x, y = unlist(d$y), paired = TRUE),
    "independent" = ttestBF(x = x, y = unlist(d$y), paired = FALSE),
    "one-sample" = ttestBF(x = x, mu = d$mu))
  e <- extractBF(bf, logbf = TRUE)
  list(log_bf = e$bf[1], error = e$error[1])
}

out <- list(bayesfactor_version = as.character(packageVersion("BayesFactor")), r_version = R.version.string,
            iterations = iterations, results = list())
for (d in input$datasets) {
  if (d$kind == "anova") {
    out$results[[d$name]] <- setNames(lapply(methods, function(m) one_anova(d, m)), methods)
  } else {
    out$results[[d$name]] <- list(ttest = one_ttest(d))
  }
}
writeLines(toJSON(out, auto_unbox = TRUE, digits = NA, pretty = TRUE), args[2])
