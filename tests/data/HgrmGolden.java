// Writes tests/data/golden.hgrm and tests/data/golden_tail.hgrm with HdrHistogram 2.1.11
// (Debian: libhdrhistogram-java) on OpenJDK 17:
//   javac -cp /usr/share/java/hdrhistogram.jar HgrmGolden.java
//   java -cp /usr/share/java/hdrhistogram.jar:. HgrmGolden > golden.hgrm
//   java -cp /usr/share/java/hdrhistogram.jar:. HgrmGolden tail > golden_tail.hgrm
// The tail histogram has 1/(1-q) tail so its percentile rows reach levels with 13 and more
// decimals (0.999975585938…), where Java's %2.12f rounds the shortest decimal digits of
// the double half-up, not its exact binary value.
import org.HdrHistogram.Histogram;
public class HgrmGolden {
    public static void main(String[] a) {
        Histogram h = new Histogram(1, 10_000_000_000L, 3);
        if (a.length > 0 && a[0].equals("tail")) {
            long n = 1_000_000;
            for (long i = 1; i <= n; i++) h.recordValue(Math.min(10_000_000_000L, 1000 * n / (n + 1 - i) + (i * 7919) % 1000));
        } else {
            for (long v = 1; v <= 10000; v++) h.recordValue(v * 1000 + (v * 7919) % 1000);
        }
        h.outputPercentileDistribution(System.out, 5, 1000.0);
    }
}
